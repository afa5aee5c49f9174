"""End-to-end speed of PoseEstimator.predict on 640x480 images, stage by stage, beside the paper's GPU.

Usage: python bench/fps.py [--checkpoint CKPT ...] [--frames 200] [--warmup 20] [--threads 1,2]
                           [--leak-frames 1000] [--peer-frames 10] [--data ../shared/data/lmo] [--json PATH]

What is timed is ``PoseEstimator.predict`` as a user calls it (detector -> ROI crop -> localizer
-> GraphCNN -> Procrustes -> lifting -> Pose objects), with the default model configuration: the
networks ``pymeshpose train`` trains (``TrainConfig()``: 128 px ROIs, 1000-vertex meshes) and the
default CenterNet detector. ``--checkpoint`` loads trained ones; without it the weights are freshly
initialised (same architecture, same cost; the poses are then meaningless).

Images: LM-O's real test images (test/000002, K from scene_camera.json) when ``--data`` holds
them, else synthetic ones (8 copies of the demo object rendered on procedural textures).

Cases, each at every thread count of ``--threads`` (pymeshpose.set_num_threads):

* one object: ``predict(image, K)``, the detector's best box (``max_detections=1``, score
  threshold 0, so that an untrained detector still yields a box), then one ROI;
* all objects (up to 8 per image): the detector runs on the image (``estimator.detect``) and
  ``predict`` gets the ground-truth boxes of every object in the image as external detections
  (an untrained detector finds nothing meaningful; a trained one would give about these boxes).
  Each object has its own network; the ROIs of one object run as one batch. ``predict`` runs
  several objects' networks at once (``PoseEstimator.object_workers``, default: one object per
  thread, each on one thread);
* all objects, sequentially: the same with ``object_workers=1`` (one object after another, each
  on every thread), the reference of the parallel case: its speed, and the largest difference
  of the poses between the two (float rounding of other thread counts), are printed.

* track: :meth:`PoseEstimator.track` on a rendered sequence of the first object (an orbit of
  ``--frames`` frames, :mod:`pymeshpose.data.sequence`, over the first image as background): the
  detector on the first frame, then the ROI from the last pose. With trained checkpoints the
  tracker runs as a user runs it (the share of frames that needed the detector is printed); with
  fresh weights, whose poses are meaningless, each frame's track is started from the previous
  frame's true pose, so that what is timed is the tracked frame's work.

The peer: PVNet's network without its RANSAC voting, i.e. a ResNet-18 trunk with PVNet's output
stride 8 (layers 3 and 4 dilated instead of strided) on the full 640 x 480 frame, random weights,
NCHW float32, plain PyTorch; timed at every thread count in the same run. Every case is printed
as a ratio to it (``peer_ratio``: the case's median over the peer's at the same thread count), so
that a figure from one CPU says something about another.

Per-stage times come from the predict call itself: ``PoseEstimator.last_timings`` (detect, crop,
network, centroid, lift, total) and forward hooks on each network's localizer and GraphCNN, which
split "network" into localizer, GraphCNN and the rest (sigmoid, Procrustes and the residual).
The paper's stages (GTX 1080 Ti, table in section 5) are matched as

    detection         = detect
    mask + centroid   = crop + localizer + centroid decoding
    GraphCNN          = GraphCNN (encoder + graph decoder)
    Procrustes + lift = Procrustes + lifting
    other             = total - the above (input checks, tensor <-> numpy, Pose objects)

Latency: wall time per frame (median and 90th percentile over ``--frames``), and the process CPU
time per frame (time.process_time, all threads), which a loaded machine inflates less than wall
time. Memory: the peak RSS (ru_maxrss) and the RSS before and after ``--leak-frames`` more frames.
"""

from __future__ import annotations

import argparse
import gc
import os
import resource
import statistics
import sys
import threading
import time
from pathlib import Path

import numpy as np
import torch
from _timing import machine, print_table, write_json

import pymeshpose
from pymeshpose import PoseEstimator
from pymeshpose.train.config import TrainConfig

#: The paper's timings on a GTX 1080 Ti, ms (17 FPS).
PAPER_MS = {"detection": 28.0, "mask_centroid": 8.0, "graphcnn": 14.0, "procrustes_lifting": 9.0, "total": 59.0}
STAGES = ("detection", "mask_centroid", "graphcnn", "procrustes_lifting", "other")
STAGE_NAMES = {
    "detection": "detection",
    "mask_centroid": "mask + centroid",
    "graphcnn": "GraphCNN",
    "procrustes_lifting": "Procrustes + lifting",
    "other": "other (checks, outputs)",
}
#: Finer stages, ms: the parts the paper's stages are made of.
PARTS = ("detect", "crop", "localizer", "centroid", "graphcnn", "procrustes", "lift", "other")
DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "lmo"
LMO_SCENE = 2


# -- images ------------------------------------------------------------------------------------


def lmo_scenes(data: Path) -> tuple[list[dict], dict]:
    """LM-O test images of scene 2: [{"image", "K", "boxes": [{"obj_id", "bbox"}]}], and the objects."""
    from pymeshpose.data.bop import BopDataset
    from pymeshpose.data.objects import ObjectModel

    ds = BopDataset(data.parent, data.name, "test")
    scenes = []
    for scene_id, im_id in ds.image_keys:
        if scene_id != LMO_SCENE:
            continue
        img = ds.image(scene_id, im_id)
        boxes = []
        for inst in img.instances:
            if inst.bbox_visib is not None and inst.bbox_visib[2] > 0 and inst.bbox_visib[3] > 0:
                x, y, w, h = (float(v) for v in inst.bbox_visib)
                # BOP's GT boxes span x .. x + w (pixel indices); the COCO bbox of those pixels is w + 1 wide
                boxes.append({"obj_id": int(inst.obj_id), "bbox": [x, y, w + 1, h + 1]})
        scenes.append({"image": img.image, "K": np.asarray(img.K, dtype=np.float64), "boxes": boxes})
    ids = sorted({b["obj_id"] for s in scenes for b in s["boxes"]})
    return scenes, {i: ObjectModel.from_bop(data / "models", i) for i in ids}


def synthetic_scenes(count: int = 16, seed: int = 0) -> tuple[list[dict], dict]:
    """8 copies of the demo object (obj_id 1..8) in random rotations on a 4 x 2 grid, 640 x 480, LM-O's K."""
    from pymeshpose.data.demo_object import make_demo_object
    from pymeshpose.data.synth import procedural_texture
    from pymeshpose.geometry import random_rotations
    from pymeshpose.render import RenderObject, render

    obj = make_demo_object()
    K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    scenes = []
    for _ in range(count):
        Rs = random_rotations(8, dtype=torch.float64).numpy()
        ts = [
            np.array([(c - 1.5) * 150.0, (r - 0.5) * 170.0, 800.0]) + rng.normal(0, 10, 3)
            for r in range(2)
            for c in range(4)
        ]
        out = render(
            [RenderObject(obj.vertices, obj.faces, R, t, colors=obj.colors) for R, t in zip(Rs, ts)],
            K,
            480,
            640,
            outputs=("rgb", "ids"),
        )
        image = np.where(out.ids[..., None] >= 0, out.rgb, procedural_texture(rng, 640, 480))
        boxes = []
        for k in range(8):
            rows, cols = np.nonzero(out.ids == k)
            if len(rows):
                boxes.append(
                    {"obj_id": k + 1, "box": [cols.min() - 0.5, rows.min() - 0.5, cols.max() + 0.5, rows.max() + 0.5]}
                )
        scenes.append({"image": np.ascontiguousarray(image, dtype=np.uint8), "K": K, "boxes": boxes})
    return scenes, {k: obj for k in range(1, 9)}


# -- stage timing ------------------------------------------------------------------------------


#: The modules each timed stage runs, as MeshPoseNet calls them: its forward runs the GraphCNN's
#: encoder and decoder itself (the latent vector also feeds the rotation head), not GraphCNN.forward.
STAGE_MODULES = {"localizer": ("localizer",), "graphcnn": ("graphcnn.encoder", "graphcnn.decoder")}


class StageHooks:
    """Forward hooks on every network's localizer and GraphCNN parts, summing their wall time per frame
    (over the objects: with objects run in parallel, ``predict``'s worker threads each time their own)."""

    def __init__(self, estimator: PoseEstimator):
        self.times = {name: 0.0 for name in STAGE_MODULES}
        self._handles = []
        for obj_id in estimator.obj_ids:
            net = estimator._net(obj_id).network
            for name, paths in STAGE_MODULES.items():
                for path in paths:
                    module = net.get_submodule(path)
                    self._handles.append(module.register_forward_pre_hook(self._start))
                    self._handles.append(module.register_forward_hook(self._stop(name)))
        self._local = threading.local()
        self._lock = threading.Lock()

    def _start(self, module, args):
        self._local.t0 = time.perf_counter()

    def _stop(self, name):
        def hook(module, args, output):
            elapsed = time.perf_counter() - self._local.t0
            with self._lock:
                self.times[name] += elapsed

        return hook

    def reset(self) -> None:
        for k in self.times:
            self.times[k] = 0.0

    def remove(self) -> None:
        for h in self._handles:
            h.remove()


def frame_parts(timings: dict, hooks: StageHooks, extra_detect: float, total: float) -> dict:
    """The finer stages of one frame in ms, from predict's ``last_timings`` and the hooks."""
    loc, gcnn = hooks.times["localizer"], hooks.times["graphcnn"]
    parts = {
        "detect": timings.get("detect", 0.0) + extra_detect,
        "crop": timings.get("crop", 0.0),
        "localizer": loc,
        "centroid": timings.get("centroid", 0.0),
        "graphcnn": gcnn,
        "procrustes": max(timings.get("network", 0.0) - loc - gcnn, 0.0),
        "lift": timings.get("lift", 0.0),
    }
    parts["other"] = max(total - sum(parts.values()), 0.0)
    return {k: v * 1e3 for k, v in parts.items()}


def paper_stages(parts: dict) -> dict:
    return {
        "detection": parts["detect"],
        "mask_centroid": parts["crop"] + parts["localizer"] + parts["centroid"],
        "graphcnn": parts["graphcnn"],
        "procrustes_lifting": parts["procrustes"] + parts["lift"],
        "other": parts["other"],
    }


def make_frame(estimator: PoseEstimator, case: str):
    """The work of one frame of a case: ``frame(scene) -> (poses returned, extra detector seconds)``.

    Without a detector (checkpoints that hold none), "one" takes the image's first GT box and "all"
    skips the detector.
    """

    def frame(scene) -> tuple[int, float]:
        if case == "one":
            dets = None if estimator.detector is not None else scene["boxes"][:1]
            return len(estimator.predict(scene["image"], scene["K"], dets)), 0.0
        t_detect = 0.0
        if estimator.detector is not None:
            t0 = time.perf_counter()
            estimator.detect(scene["image"])
            t_detect = time.perf_counter() - t0
        return len(estimator.predict(scene["image"], scene["K"], scene["boxes"])), t_detect

    return frame


def run_case(estimator: PoseEstimator, scenes: list[dict], case: str, frames: int, warmup: int) -> dict:
    """Times ``frames`` frames (after ``warmup``) of one case; returns latency statistics and stages."""
    hooks = StageHooks(estimator)
    frame = make_frame(estimator, case)
    estimator.object_workers = 1 if case == "all_sequential" else None
    try:
        for i in range(warmup):
            frame(scenes[i % len(scenes)])
        walls, cpus, parts, objects = [], [], [], []
        for i in range(frames):
            scene = scenes[i % len(scenes)]
            hooks.reset()
            c0, t0 = time.process_time(), time.perf_counter()
            n, t_detect = frame(scene)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            walls.append(wall * 1e3)
            cpus.append(cpu * 1e3)
            objects.append(n)
            parts.append(frame_parts(estimator.last_timings, hooks, t_detect, wall))
    finally:
        hooks.remove()
        estimator.object_workers = None
    median_parts = {k: statistics.median(p[k] for p in parts) for k in PARTS}
    median = statistics.median(walls)
    return {
        "case": case,
        "threads": pymeshpose.get_num_threads(),
        "frames": frames,
        "objects_per_frame": float(np.mean(objects)),
        "median_ms": median,
        "p90_ms": float(np.percentile(walls, 90)),
        "fps": 1e3 / median,
        "cpu_ms": statistics.median(cpus),
        "parts_ms": median_parts,
        "stages_ms": paper_stages(median_parts),
    }


# -- the peer network ---------------------------------------------------------------------------


class _BasicBlock(torch.nn.Module):
    def __init__(self, cin: int, cout: int, stride: int = 1, dilation: int = 1):
        super().__init__()
        nn = torch.nn
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, padding=dilation, dilation=dilation, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, padding=dilation, dilation=dilation, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.down = None
        if stride != 1 or cin != cout:
            self.down = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x):
        y = torch.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return torch.relu(y + (x if self.down is None else self.down(x)))


def peer_network() -> torch.nn.Module:
    """PVNet's ResNet-18 trunk: ResNet-18 without its pooling and classifier, output stride 8
    (layers 3 and 4 keep the resolution and dilate by 2 and 4), random weights, eval mode."""
    nn = torch.nn
    layers = [nn.Conv2d(3, 64, 7, 2, 3, bias=False), nn.BatchNorm2d(64), nn.ReLU(), nn.MaxPool2d(3, 2, 1)]
    for cin, cout, stride, dilation in ((64, 64, 1, 1), (64, 128, 2, 1), (128, 256, 1, 2), (256, 512, 1, 4)):
        layers += [_BasicBlock(cin, cout, stride, dilation), _BasicBlock(cout, cout, 1, dilation)]
    torch.manual_seed(0)
    return nn.Sequential(*layers).eval()


def time_peer(height: int, width: int, frames: int, warmup: int = 2) -> dict:
    """Median wall time of the peer network on one (1, 3, height, width) frame at the current thread count."""
    net = peer_network()
    x = torch.rand(1, 3, height, width)
    with torch.inference_mode():
        for _ in range(warmup):
            net(x)
        walls = []
        for _ in range(frames):
            t0 = time.perf_counter()
            net(x)
            walls.append((time.perf_counter() - t0) * 1e3)
    return {
        "threads": pymeshpose.get_num_threads(),
        "frames": frames,
        "median_ms": statistics.median(walls),
        "input": [1, 3, height, width],
    }


# -- tracking -----------------------------------------------------------------------------------


def tracking_sequence(estimator: PoseEstimator, scenes: list[dict], count: int) -> dict:
    """A rendered orbit of the estimator's first object over the first scene's image: frames, K, poses."""
    from pymeshpose.data.sequence import orbit_poses, render_sequence

    obj_id = estimator.obj_ids[0]
    K = np.asarray(scenes[0]["K"], np.float64)
    h, w = scenes[0]["image"].shape[:2]
    poses = orbit_poses(count, K, w, h)
    frames = render_sequence(estimator.object(obj_id), K, w, h, poses, scenes[0]["image"])
    return {"obj_id": obj_id, "K": K, "poses": poses, "frames": frames}


def run_track(estimator: PoseEstimator, sequence: dict, trained: bool, warmup: int) -> dict:
    """Times ``PoseTracker.step`` on every frame of the sequence (module docstring: trained or fresh weights)."""
    from pymeshpose.tracking import PoseTracker

    obj_id, K, poses, frames = sequence["obj_id"], sequence["K"], sequence["poses"], sequence["frames"]
    settings = {} if trained else {"min_relative_score": 0.0, "min_mask": 0.0, "max_scale_change": 1e300}
    tracker = PoseTracker(estimator, K, obj_ids=[obj_id], **settings)
    for k in range(min(warmup, len(frames))):
        tracker.step(frames[k])
    tracker.reset()
    walls, cpus, detected = [], [], 0
    for k, image in enumerate(frames):
        if not trained and k > 0:
            tracker.start(obj_id, *poses[k - 1])
        c0, t0 = time.process_time(), time.perf_counter()
        result = tracker.step(image)
        walls.append((time.perf_counter() - t0) * 1e3)
        cpus.append((time.process_time() - c0) * 1e3)
        detected += int(result.detected)
    tracked = walls[1:] if len(walls) > 1 else walls
    median = statistics.median(tracked)
    return {
        "case": "track",
        "threads": pymeshpose.get_num_threads(),
        "frames": len(frames),
        "objects_per_frame": 1.0,
        "median_ms": median,
        "p90_ms": float(np.percentile(tracked, 90)),
        "fps": 1e3 / median,
        "cpu_ms": statistics.median(cpus[1:] if len(cpus) > 1 else cpus),
        "detected_frames": detected,
        "weights": "trained" if trained else "fresh (track restarted from GT)",
    }


# -- agreement with the reference paths ---------------------------------------------------------


def postprocess_agreement(estimator: PoseEstimator, scenes: list[dict], count: int = 10) -> dict:
    """The C++ post-processing kernels against their PyTorch reference, on predict's own outputs.

    For every pose of the all-objects case on ``count`` images, the centroid (sub-pixel peak of the
    pose's heatmap) and the lifting (mask box, distance iteration) are recomputed by the PyTorch
    paths from the pose's heatmap, mask and allocentric rotation, and compared with what predict
    returned.
    """
    from pymeshpose.data.crops import roi_matrix
    from pymeshpose.geometry.lifting import _lift_from_mask_box_torch, _mask_box_diagonal_torch
    from pymeshpose.inference import clean_masks
    from pymeshpose.models.localizer import _decode_centroid_torch

    f64 = torch.float64
    duv = dR = dt = 0.0
    n = 0
    for s in scenes[:count]:
        for pose in estimator.predict(s["image"], s["K"], s["boxes"]):
            net = estimator._net(pose.obj_id)
            A = roi_matrix(pose.roi, net.roi_size)
            uv_roi = (A @ np.append(pose.centroid, 1.0))[:2]
            uv = _decode_centroid_torch(torch.from_numpy(pose.heatmap)[None, None], 4)[0]
            duv = max(duv, float(np.abs(uv[0].double().numpy() - uv_roi).max()))
            # predict measures the box without the mask's speckle (C++ labelling); the reference: OpenCV's
            mask = clean_masks(pose.mask[None].astype(np.float64), estimator.mask_threshold)
            diag = _mask_box_diagonal_torch(torch.from_numpy(mask), estimator.mask_threshold)
            R, t = _lift_from_mask_box_torch(
                torch.from_numpy(pose.R_allo)[None],
                uv.to(f64),
                diag,
                torch.from_numpy(A @ s["K"])[None],
                net.hull,
                estimator.reference_distance,
                estimator.lift_iterations,
            )
            dR = max(dR, float(np.abs(R[0].numpy() - pose.R).max()))
            dt = max(dt, float(np.abs(t[0].numpy() - pose.t).max()))
            n += 1
    return {"poses": n, "max_abs_duv_px": duv, "max_abs_dR": dR, "max_abs_dt_mm": dt}


def parallel_agreement(estimator: PoseEstimator, scenes: list[dict], count: int = 10) -> dict:
    """The all-objects poses of predict with objects in parallel (the default) against one object
    after another (``object_workers=1``), at 2 threads: max |difference| over ``count`` images."""
    before = pymeshpose.get_num_threads()
    pymeshpose.set_num_threads(2)
    diffs = {"R": 0.0, "t_mm": 0.0, "mesh_mm": 0.0}
    n = 0
    try:
        for s in scenes[:count]:
            estimator.object_workers = None
            parallel = estimator.predict(s["image"], s["K"], s["boxes"])
            estimator.object_workers = 1
            sequential = estimator.predict(s["image"], s["K"], s["boxes"])
            for p, q in zip(parallel, sequential):
                for key, a, b in (("R", p.R, q.R), ("t_mm", p.t, q.t), ("mesh_mm", p.mesh, q.mesh)):
                    diffs[key] = max(diffs[key], float(np.abs(a - b).max()))
                n += 1
    finally:
        estimator.object_workers = None
        pymeshpose.set_num_threads(before)
    return {"poses": n, **{f"max_abs_d{k}": v for k, v in diffs.items()}}


def _network_outputs(net, x: torch.Tensor) -> dict:
    out = net(x)
    return {
        "mask": torch.sigmoid(out["masks"][0]),
        "heatmap": out["heatmaps"][0],
        "mesh_mm": out["mesh"],
        "R_a": out["R_a"],
        "residual_mm": out["residual"],
    }


@torch.inference_mode()
def network_agreement(estimator: PoseEstimator, scenes: list[dict], count: int = 10) -> dict:
    """MeshPoseNet on the ROI crops predict used: channels-last (what predict runs) against NCHW,
    and, as the scale of float rounding, NCHW at 1 thread against 2 threads. Max |difference| of
    each output over the poses of the all-objects case on ``count`` images."""
    layout = {}
    threads = {}
    n = 0
    before = pymeshpose.get_num_threads()
    for s in scenes[:count]:
        for pose in estimator.predict(s["image"], s["K"], s["boxes"]):
            net = estimator._net(pose.obj_id).network
            x = torch.from_numpy(pose.roi_image[None]).permute(0, 3, 1, 2).float().div_(255.0)
            pymeshpose.set_num_threads(1)
            nchw = _network_outputs(net, x.contiguous())
            cl = _network_outputs(net, x.contiguous(memory_format=torch.channels_last))
            pymeshpose.set_num_threads(2)
            nchw2 = _network_outputs(net, x.contiguous())
            for k in nchw:
                layout[k] = max(layout.get(k, 0.0), float((cl[k] - nchw[k]).abs().max()))
                threads[k] = max(threads.get(k, 0.0), float((nchw2[k] - nchw[k]).abs().max()))
            n += 1
    pymeshpose.set_num_threads(before)
    return {"poses": n, "channels_last_vs_nchw": layout, "two_vs_one_thread": threads}


# -- memory ------------------------------------------------------------------------------------


def cpu_model() -> str:
    """The CPU's model name (lscpu's "Model name", from /proc/cpuinfo), or the platform's processor string."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform

    return platform.processor() or platform.machine()


def rss_mb() -> float:
    """Current resident set size, MiB (Linux /proc; elsewhere the peak, ru_maxrss)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return peak_rss_mb()


def peak_rss_mb() -> float:
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 2**20 if sys.platform == "darwin" else peak / 2**10  # bytes on macOS, KiB on Linux


def leak_check(estimator: PoseEstimator, scenes: list[dict], frames: int) -> dict:
    """RSS before and after ``frames`` one-object frames (after a warm-up pass over the images)."""
    frame = make_frame(estimator, "one")
    for s in scenes:
        frame(s)
    gc.collect()
    before = rss_mb()
    for i in range(frames):
        frame(scenes[i % len(scenes)])
    gc.collect()
    after = rss_mb()
    return {"frames": frames, "rss_before_mb": before, "rss_after_mb": after, "growth_mb": after - before}


# -- report ------------------------------------------------------------------------------------


def targets(cases: list[dict], threads: int) -> list[dict]:
    """The targets at ``threads`` threads (the one-object case, and the all-objects FPS)."""
    one = next((c for c in cases if c["case"] == "one" and c["threads"] == threads), None)
    many = next((c for c in cases if c["case"] == "all" and c["threads"] == threads), None)
    rows = []
    if one is not None:
        rows += [
            {
                "target": f"end to end >= 30 FPS (median <= 33.3 ms), {threads} thread{'s' * (threads > 1)}, "
                "one object",
                "value": f"{one['fps']:.1f} FPS ({one['median_ms']:.1f} ms)",
                "met": one["median_ms"] <= 1e3 / 30,
            },
            {
                "target": "lifting (after Procrustes) <= 0.2 ms",
                "value": f"{one['parts_ms']['lift']:.3f} ms",
                "met": one["parts_ms"]["lift"] <= 0.2,
            },
            {
                "target": "GraphCNN stage <= 5 ms",
                "value": f"{one['stages_ms']['graphcnn']:.2f} ms",
                "met": one["stages_ms"]["graphcnn"] <= 5.0,
            },
        ]
    if one is not None and "peer_ratio" in one:
        rows.append(
            {
                "target": "one object <= 0.08x of the peer network's time (30 FPS where it takes 370 ms)",
                "value": f"{one['peer_ratio']:.3f}x",
                "met": one["peer_ratio"] <= 0.08,
            }
        )
    if many is not None:
        rows.append(
            {
                "target": f">= 10 FPS with all objects ({many['objects_per_frame']:.1f} per image)",
                "value": f"{many['fps']:.1f} FPS ({many['median_ms']:.1f} ms)",
                "met": many["fps"] >= 10.0,
            }
        )
    track = next((c for c in cases if c["case"] == "track" and c["threads"] == threads), None)
    if track is not None:
        rows.append(
            {
                "target": ">= 60 FPS tracking one object",
                "value": f"{track['fps']:.1f} FPS "
                f"({track['median_ms']:.1f} ms, {track['detected_frames']} of {track['frames']} frames detected)",
                "met": track["fps"] >= 60.0,
            }
        )
    return rows


def print_report(
    cases: list[dict], peers: dict, target_rows: list[dict], memory: dict, agreement: dict, info: dict
) -> None:
    print(f"\n{info['weights']}; images: {info['images']}; CPU: {info['cpu']}; load average {info['load_average']}")
    print(
        "peer: PVNet's network without RANSAC (ResNet-18 trunk, output stride 8, full frame, random weights): "
        + ", ".join(f"{p['median_ms']:.1f} ms at {n} thread{'s' * (n > 1)}" for n, p in peers.items())
    )
    print_table(
        [
            {
                "threads": c["threads"],
                "case": c["case"],
                "objects": c["objects_per_frame"],
                "median_ms": c["median_ms"],
                "p90_ms": c["p90_ms"],
                "fps": c["fps"],
                "peer_ratio": f"{c['peer_ratio']:.3f}x",
                "cpu_ms": c["cpu_ms"],
                "detected": c.get("detected_frames", ""),
            }
            for c in cases
        ],
        ["threads", "case", "objects", "median_ms", "p90_ms", "fps", "peer_ratio", "cpu_ms", "detected"],
    )
    cases = [c for c in cases if "stages_ms" in c]
    print("\nstages (median ms per frame) beside the paper (GTX 1080 Ti)")
    rows = []
    for stage in STAGES:
        row = {"stage": STAGE_NAMES[stage], "paper": PAPER_MS.get(stage)}
        for c in cases:
            row[f"{c['case']}@{c['threads']}"] = c["stages_ms"][stage]
        rows.append(row)
    total = {"stage": "total (median frame)", "paper": PAPER_MS["total"]}
    for c in cases:
        total[f"{c['case']}@{c['threads']}"] = c["median_ms"]
    rows.append(total)
    print_table(rows, ["stage", "paper"] + [f"{c['case']}@{c['threads']}" for c in cases])
    print("\nparts (median ms per frame)")
    print_table(
        [{"part": p, **{f"{c['case']}@{c['threads']}": c["parts_ms"][p] for c in cases}} for p in PARTS],
        ["part"] + [f"{c['case']}@{c['threads']}" for c in cases],
    )
    print(f"\nmemory: peak RSS {memory['peak_rss_mb']:.0f} MiB", end="")
    leak = memory.get("leak")
    if leak:
        print(
            f"; RSS {leak['rss_before_mb']:.1f} -> {leak['rss_after_mb']:.1f} MiB over {leak['frames']} frames "
            f"({leak['growth_mb']:+.1f} MiB)"
        )
    else:
        print()
    post = agreement["postprocess"]
    print(
        f"\nagreement: C++ centroid + lifting vs the PyTorch paths on the same network outputs ({post['poses']} "
        f"poses): max |d centroid| {post['max_abs_duv_px']:.1e} px, max |dR| {post['max_abs_dR']:.1e}, "
        f"max |dt| {post['max_abs_dt_mm']:.1e} mm"
    )
    par = agreement["objects_in_parallel"]
    print(
        f"agreement: all objects in parallel vs one after another, 2 threads ({par['poses']} poses): max |dR| "
        f"{par['max_abs_dR']:.1e}, max |dt| {par['max_abs_dt_mm']:.1e} mm, "
        f"max |d mesh| {par['max_abs_dmesh_mm']:.1e} mm"
    )
    net = agreement["network"]
    print(f"agreement: MeshPoseNet on predict's crops ({net['poses']} ROIs), max |difference| of each output")
    print_table(
        [
            {"variant": name, **{k: f"{v:.1e}" for k, v in net[key].items()}}
            for name, key in (
                ("channels-last vs NCHW (1 thread)", "channels_last_vs_nchw"),
                ("NCHW: 2 threads vs 1", "two_vs_one_thread"),
            )
        ],
        ["variant", "mask", "heatmap", "mesh_mm", "R_a", "residual_mm"],
    )
    print("\ntargets")
    print_table([{**r, "met": "met" if r["met"] else "NOT MET"} for r in target_rows], ["target", "value", "met"])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--detector",
        metavar="FILE",
        help="with --checkpoint: a trained detector (pymeshpose train --detector's detector.pt)",
    )
    parser.add_argument(
        "--checkpoint",
        action="append",
        default=[],
        metavar="CKPT",
        help="a trained checkpoint (repeat for several objects); default: fresh weights",
    )
    parser.add_argument(
        "--data",
        type=Path,
        default=DEFAULT_DATA,
        help="BOP LM-O folder (test/000002, models); synthetic images when missing",
    )
    parser.add_argument("--frames", type=int, default=200, help="timed frames per case")
    parser.add_argument("--warmup", type=int, default=20, help="untimed frames before each case")
    parser.add_argument("--threads", default="1,2", help="comma-separated thread counts")
    parser.add_argument("--leak-frames", type=int, default=1000, help="frames of the memory-growth check (0: skip)")
    parser.add_argument(
        "--agreement-images", type=int, default=10, help="images of the comparisons with the reference paths"
    )
    parser.add_argument("--peer-frames", type=int, default=10, help="timed frames of the peer network per thread count")
    parser.add_argument("--json", type=Path, default=None, help="also write the results there")
    args = parser.parse_args(argv)
    if args.frames < 1 or args.warmup < 0 or args.leak_frames < 0 or args.agreement_images < 1 or args.peer_frames < 1:
        parser.error("--frames, --agreement-images and --peer-frames must be >= 1, --warmup and --leak-frames >= 0")
    try:
        threads = [int(t) for t in args.threads.split(",")]
    except ValueError:
        parser.error(f"--threads: expected comma-separated integers, got {args.threads!r}")
    if any(t < 1 for t in threads):
        parser.error(f"--threads: expected counts >= 1, got {args.threads!r}")

    if (args.data / "test" / f"{LMO_SCENE:06d}").is_dir():
        scenes, objects = lmo_scenes(args.data)
        images = f"LM-O test/{LMO_SCENE:06d} ({len(scenes)} real images, GT boxes for the all-objects case)"
    else:
        scenes, objects = synthetic_scenes()
        images = f"synthetic ({len(scenes)} images of 8 demo objects; {args.data} not found)"
    h, w = scenes[0]["image"].shape[:2]
    if args.checkpoint:
        models_dir = args.data / "models" if (args.data / "models").is_dir() else None
        estimator = PoseEstimator.load(args.checkpoint, models_dir=models_dir, detector=args.detector)
        weights = f"trained checkpoints {[str(c) for c in args.checkpoint]}"
        if estimator.detector is None:
            print("the checkpoints hold no detector: the detector stage is not timed", file=sys.stderr)
    else:
        estimator = PoseEstimator.from_config(TrainConfig(), objects)
        weights = "freshly initialised weights of the default architecture (TrainConfig())"
    for s in scenes:
        s["boxes"] = [b for b in s["boxes"] if b["obj_id"] in estimator.obj_ids]
    scenes = [s for s in scenes if s["boxes"]]
    if not scenes:
        parser.error(f"no image shows an object of the checkpoints ({list(estimator.obj_ids)})")
    estimator.max_detections, estimator.detector_threshold = 1, 0.0

    sequence = tracking_sequence(estimator, scenes, max(args.frames, 2))
    cases, peers = [], {}
    for n in threads:
        pymeshpose.set_num_threads(n)
        peers[n] = time_peer(h, w, args.peer_frames)
        print(f"{n} thread(s), peer network: median {peers[n]['median_ms']:.1f} ms", file=sys.stderr)
        for case in ("one", "all", "all_sequential"):
            cases.append(run_case(estimator, scenes, case, args.frames, args.warmup))
            print(f"{n} thread(s), {case}: median {cases[-1]['median_ms']:.1f} ms", file=sys.stderr)
        cases.append(run_track(estimator, sequence, bool(args.checkpoint), args.warmup))
        print(f"{n} thread(s), track: median {cases[-1]['median_ms']:.1f} ms", file=sys.stderr)
    for c in cases:
        c["peer_ratio"] = c["median_ms"] / peers[c["threads"]]["median_ms"]
    leak = None
    if args.leak_frames:
        pymeshpose.set_num_threads(max(threads))
        leak = leak_check(estimator, scenes, args.leak_frames)
    memory = {"peak_rss_mb": peak_rss_mb(), "leak": leak}
    agreement = {
        "postprocess": postprocess_agreement(estimator, scenes, args.agreement_images),
        "objects_in_parallel": parallel_agreement(estimator, scenes, args.agreement_images),
        "network": network_agreement(estimator, scenes, args.agreement_images),
    }
    info = {
        "weights": weights,
        "images": f"{images}, {w}x{h}",
        "cpu": cpu_model(),
        "load_average": [round(x, 2) for x in os.getloadavg()],
    }
    ref_threads = 2 if 2 in threads else max(threads)
    target_rows = targets(cases, ref_threads)
    print_report(cases, peers, target_rows, memory, agreement, info)
    if args.json is not None:
        ref = next(c for c in cases if c["case"] == "one" and c["threads"] == ref_threads)
        write_json(
            args.json,
            {
                "fps": ref["fps"],
                "median_ms": ref["median_ms"],
                "p90_ms": ref["p90_ms"],
                "stages_ms": ref["stages_ms"],
                "parts_ms": ref["parts_ms"],
                "threads": ref_threads,
                "peer_ratio": ref["peer_ratio"],
                "peer": list(peers.values()),
                "paper_ms": PAPER_MS,
                "cases": cases,
                "targets": target_rows,
                "memory": memory,
                "agreement": agreement,
                **info,
                "machine": machine(),
            },
        )
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
