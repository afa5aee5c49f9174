"""The pose estimator (:class:`PoseEstimator`); the pipeline it runs is :mod:`pymeshpose.inference`'s."""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Mapping, Sequence

import numpy as np
import torch

from pymeshpose import _core
from pymeshpose._checks import check_pinhole, check_rgb_image
from pymeshpose.data.crops import crop_roi, roi_matrix
from pymeshpose.data.objects import ObjectModel
from pymeshpose.geometry.boxes import ROI_PAD
from pymeshpose.geometry.boxes import square_roi as roi_from_box
from pymeshpose.geometry.lifting import MASK_MIN_FRACTION, lift_network_outputs
from pymeshpose.inference.loading import level0_faces, load_networks
from pymeshpose.inference.pose import SCORE_ALPHA, Pose
from pymeshpose.models.detections import parse_detections
from pymeshpose.models.localizer import decode_centroid, gaussian_heatmap
from pymeshpose.render import RenderObject, render

__all__ = ["PoseEstimator"]

#: The timed stages of :meth:`PoseEstimator.estimate` (``last_timings``), in order.
_STAGES = ("crop", "network", "centroid", "lift", "output")

#: What :attr:`Pose.score` can be (:class:`PoseEstimator`'s ``score``).
SCORES = ("silhouette", "reconstruction")


def _check_scales(scales) -> tuple[float, ...]:
    try:
        out = tuple(float(f) for f in scales)
    except (TypeError, ValueError):
        raise ValueError(f"roi_scales: expected a sequence of factors > 0, got {scales!r}") from None
    if not out or any(isinstance(f, bool) or not (f > 0 and math.isfinite(f)) for f in scales):
        raise ValueError(f"roi_scales: expected a non-empty sequence of finite factors > 0, got {scales!r}")
    return out


def _offsets(shift: float) -> list[tuple[float, float]]:
    """The centre moves of the framings, in box sides: none, and the four diagonals where shift > 0."""
    return [(0.0, 0.0)] + ([(dx, dy) for dx in (-shift, shift) for dy in (-shift, shift)] if shift > 0 else [])


def _framings(boxes: np.ndarray, scales: Sequence[float], shift: float) -> tuple[np.ndarray, np.ndarray]:
    """The ROI framings of each box (:class:`PoseEstimator`'s ``roi_scales``, ``roi_shift``):
    (N * H, 4) boxes and the (N * H,) index of the box each one frames."""
    offsets = _offsets(shift)
    centre = 0.5 * (boxes[:, :2] + boxes[:, 2:])
    half = 0.5 * (boxes[:, 2:] - boxes[:, :2])
    side = 2.0 * half.max(axis=1, keepdims=True)
    out = [
        np.concatenate([centre + np.array(o) * side - f * half, centre + np.array(o) * side + f * half], axis=1)
        for f in scales
        for o in offsets
    ]
    framed = np.stack(out, axis=1).reshape(-1, 4)
    return framed, np.repeat(np.arange(len(boxes)), len(out))


class _ObjectNet:
    """A pose network with the object data inference needs (its diameter, convex-hull points, the
    output mesh's faces)."""

    def __init__(self, network: torch.nn.Module, model: ObjectModel, faces=None, pad: float = ROI_PAD):
        import trimesh

        self.network = network
        self.pad = float(pad)
        self.model = model
        self.faces = None if faces is None else np.asarray(faces, dtype=np.int64)
        self.diameter = float(model.diameter)
        try:
            hull = trimesh.convex.convex_hull(model.vertices)
            points = np.asarray(hull.vertices, dtype=np.float64)
        except Exception:  # noqa: BLE001 - a degenerate (flat) model has no 3D hull; its vertices do the same job
            points = np.asarray(model.vertices, dtype=np.float64)
        self.hull = torch.from_numpy(np.ascontiguousarray(points))
        self._silhouette_mesh = None

    @property
    def roi_size(self) -> int:
        return int(self.network.roi_size)

    def silhouette_mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """(vertices, faces) rendered for the silhouette score: the network's output mesh (about
        1000 vertices, ~0.2 ms a 128 px ROI) where its faces are known, else the object's model."""
        if self._silhouette_mesh is None:
            if self.faces is not None:
                v = self.network.canonical.detach().cpu().double().numpy()
                self._silhouette_mesh = (np.ascontiguousarray(v), self.faces)
            else:
                self._silhouette_mesh = (np.asarray(self.model.vertices, np.float64), np.asarray(self.model.faces))
        return self._silhouette_mesh


class PoseEstimator:
    """Estimates 6D poses of known objects in RGB images (module docstring).

    Build it with :meth:`load` from training checkpoints, or directly from networks.

    Args:
        networks: {obj_id: MeshPoseNet} trained networks (eval mode is set here).
        objects: {obj_id: ObjectModel} the models the networks were trained on (mm).
        detector: optional CenterNet-style detector (:class:`pymeshpose.models.detector.CenterNetDetector`)
            used when ``predict`` gets no detections.
        pad: ROI padding factor: one for every network, {obj_id: factor}, or None for
            :data:`pymeshpose.geometry.boxes.ROI_PAD` (1.5); it must be what each network was trained
            with, which :meth:`load` reads from the checkpoints (:meth:`roi_pad`).
        score_alpha: alpha of the score (module docstring), > 0.
        lift_iterations: fixed-point steps of the distance (1: the paper's single ratio).
        reference_distance: mm, where the model is first placed to measure its projected box.
        mask_threshold: mask probability above which a pixel is the object (for the mask's box).
        detector_threshold, max_detections: the detector's score threshold and per-image cap.
        max_per_object: optional: each object's best ``max_per_object`` detections in an image,
            whatever the other objects score (``max_detections`` then does not apply), for a low
            ``detector_threshold``; None: the image's best ``max_detections``.
        score: what :attr:`Pose.score` is (module docstring): ``"silhouette"`` (default), the
            pose's ``silhouette_iou``, the agreement of the predicted mask with the object rendered
            in the estimated pose; or ``"reconstruction"``, the paper's self-validation, the
            reconstruction score times the detection score. On the 50 real LM-O images the first
            picks far better among an object's detections and framings (docs/benchmarks.md).
        roi_scales, roi_shift: the ROI framings :meth:`predict` tries per detection (the pose
            network is sensitive to how a detector's box frames the object): the box scaled by each
            of ``roi_scales`` about its centre and, where ``roi_shift > 0``, also moved by
            ``+-roi_shift`` times its longer side along both diagonals (so ``len(roi_scales) * 5``
            framings); the pose that scores best is the detection's. The default, one framing, is
            the box as it is.
        mesh_faces: optional {obj_id: (F, 3) int64} faces of each network's output mesh (level 0 of
            its mesh hierarchy), for pictures of the reconstruction.
        object_workers: how many objects' networks :meth:`predict` runs at once when an image holds
            several objects (each on ``torch.get_num_threads() // object_workers`` threads, at least
            one, in a thread pool of the estimator); None: as many as there are threads (the
            networks' small convolutions use two threads poorly, two objects at once use them
            fully); 1: one object after another, each on all threads. The poses do not depend on
            the number of workers beyond float rounding (a convolution's result can change in its
            last bits with its thread count), and a given setting always gives the same poses.
    """

    def __init__(
        self,
        networks: Mapping[int, torch.nn.Module],
        objects: Mapping[int, ObjectModel],
        detector=None,
        *,
        pad: float | Mapping[int, float] | None = None,
        score_alpha: float = SCORE_ALPHA,
        lift_iterations: int = 3,
        reference_distance: float = 1000.0,
        mask_threshold: float = 0.5,
        detector_threshold: float = 0.3,
        max_detections: int = 20,
        max_per_object: int | None = None,
        mesh_faces: Mapping[int, Any] | None = None,
        object_workers: int | None = None,
        score: str = "silhouette",
        roi_scales: Sequence[float] = (1.0,),
        roi_shift: float = 0.0,
    ):
        missing = sorted(set(networks) - set(objects))
        if missing:
            raise ValueError(f"objects: expected an ObjectModel for every network, missing obj_id {missing}")
        if not (score_alpha > 0 and math.isfinite(score_alpha)):
            raise ValueError(f"score_alpha: expected a finite value > 0, got {score_alpha!r}")
        pads = dict(pad) if isinstance(pad, Mapping) else dict.fromkeys(networks, ROI_PAD if pad is None else pad)
        for k in networks:
            p = pads.setdefault(k, ROI_PAD)
            if isinstance(p, bool) or not isinstance(p, (int, float)) or not (p > 0 and math.isfinite(p)):
                raise ValueError(f"pad: expected a finite factor > 0 for object {k}, got {p!r}")
        if object_workers is not None and not (
            isinstance(object_workers, int) and not isinstance(object_workers, bool) and object_workers >= 1
        ):
            raise ValueError(f"object_workers: expected None or an integer >= 1, got {object_workers!r}")
        if isinstance(detector_threshold, bool) or not (
            isinstance(detector_threshold, (int, float)) and 0 <= detector_threshold <= 1
        ):
            raise ValueError(f"detector_threshold: expected a score in [0, 1], got {detector_threshold!r}")
        if isinstance(max_detections, bool) or not isinstance(max_detections, int) or max_detections < 1:
            raise ValueError(f"max_detections: expected an integer >= 1, got {max_detections!r}")
        if max_per_object is not None and (
            isinstance(max_per_object, bool) or not isinstance(max_per_object, int) or max_per_object < 1
        ):
            raise ValueError(f"max_per_object: expected None or an integer >= 1, got {max_per_object!r}")
        if score not in SCORES:
            raise ValueError(f"score: expected one of {', '.join(SCORES)}, got {score!r}")
        scales = _check_scales(roi_scales)
        if isinstance(roi_shift, bool) or not isinstance(roi_shift, (int, float)) or not 0 <= roi_shift < 1:
            raise ValueError(f"roi_shift: expected a fraction of the box side in [0, 1), got {roi_shift!r}")
        faces = mesh_faces or {}
        self._nets = {int(k): _ObjectNet(net.eval(), objects[k], faces.get(k), pads[k]) for k, net in networks.items()}
        self.detector = None if detector is None else detector.eval()
        self.score_alpha = float(score_alpha)
        self.lift_iterations = int(lift_iterations)
        self.reference_distance = float(reference_distance)
        self.mask_threshold = float(mask_threshold)
        self.detector_threshold = float(detector_threshold)
        self.max_detections = int(max_detections)
        self.max_per_object = max_per_object
        self.object_workers = object_workers
        self.score = score
        self.roi_scales = scales
        self.roi_shift = float(roi_shift)
        self._pools: dict[int, ThreadPoolExecutor] = {}
        self._pool_lock = threading.Lock()
        #: seconds spent in each stage by the last call: detect (the detector), crop (ROIs to a
        #: tensor), network (localizer, GraphCNN, Procrustes), centroid (mask sigmoid, heatmap peak),
        #: lift (rotation and distance), output (Pose objects), total; summed over the objects
        self.last_timings: dict[str, float] = {}

    # -- construction ---------------------------------------------------------------------------

    @classmethod
    def load(
        cls,
        checkpoints,
        *,
        objects: Mapping[int, ObjectModel] | None = None,
        models_dir=None,
        detector=None,
        device: str = "cpu",
        fuse: bool = True,
        **options,
    ) -> "PoseEstimator":
        """Loads pose networks from training checkpoints, release files or a shipped model set.

        * A training checkpoint (``pymeshpose train``'s best.pt / last.pt): the network is rebuilt
          from the object's model and the checkpoint's config (ROI size, mesh hierarchy), and the
          hierarchy's fingerprint must match the one saved at training.
        * A release file (``pymeshpose export``, :mod:`pymeshpose.models.release`): holds the
          network, its mesh hierarchy and the object's model, so no models folder is needed; a
          model given by ``objects`` or ``models_dir`` replaces the stored one and must be the same
          mesh (the content hash recorded at export). A detector release among the files is the
          estimator's detector.
        * A release without the mesh (``pymeshpose export --no-mesh``, as the shipped sets are)
          loaded with no model given: the object model is the network's output mesh (level 0 of
          its hierarchy, about ``mesh_vertices`` vertices, mm, model frame, no colours) with the
          stored diameter and symmetries. The network's outputs (``Pose.mesh``, mask, heatmap,
          centroid, residual), R and the score (from the diameter) are those of the full model;
          t differs in length only, along the same ray, because the distance is lifted with the
          output mesh's convex hull instead of the full model's (relative difference of the
          projected box, hence of the distance, below 1% for the LM-O objects; docs/usage.md).
          ``object(obj_id)`` is then that mesh, so metrics and pictures computed from it use it:
          give ``models_dir`` (``pymeshpose eval`` does) where they should use the full model.
        * The name of a model set shipped in the package (``"lmo"``: the release files in
          ``pymeshpose/weights/lmo/``, pose networks ``obj_XXXXXX.pt`` and ``detector.pt``): a
          string that names no existing path and has no folder separator or file extension
          (:func:`pymeshpose.models.release.resolve_checkpoints`). A set holding only a detector
          gives an estimator with no pose network: :meth:`detect` works, :meth:`predict` finds no poses.

        Args:
            checkpoints: a checkpoint or release path or a shipped set's name, or several (one per object).
            objects: optional {obj_id: ObjectModel}; else each model is read from ``models_dir``, or
                from ``<bop_root>/<dataset>/models`` of the checkpoint's config (release files: the
                model they hold, or for a release without it the network's output mesh).
            models_dir: a BOP models folder holding ``obj_{obj_id:06d}.ply`` (and models_info.json).
            detector: a CenterNetDetector, a shipped set's name (its ``detector.pt``), or a file
                holding a ``"detector"`` entry
                ({"object_ids", "input_size", "state_dict"}, optionally "widths" and "head_channels";
                a detector file or a detector release); None: the first checkpoint, release or
                shipped set with a detector, if any.
            device: "cpu" or "cuda".
            fuse: fold BatchNorm into the convolutions (faster; the networks are then inference-only).
            **options: the constructor's keyword options (pad, score_alpha, ...).

        Raises:
            CheckpointError: a missing, corrupt or incompatible checkpoint or release file, or a
                model that is not the mesh a network was trained on (names the file).
            FileNotFoundError: the object's model cannot be found (names the path).
            ValueError: no file, an unknown shipped set's name (lists the shipped sets), or two
                files for one object.
        """
        networks, models, detector, faces, pads = load_networks(
            checkpoints, objects, models_dir, detector, device, fuse
        )
        options.setdefault("pad", pads)
        return cls(networks, models, detector, mesh_faces=faces, **options)

    @classmethod
    def from_config(
        cls,
        config,
        objects: Mapping[int, ObjectModel],
        *,
        detector: bool = True,
        device: str = "cpu",
        fuse: bool = True,
        **options,
    ) -> PoseEstimator:
        """An estimator of the architecture ``pymeshpose train`` builds, with freshly initialised weights.

        Each object's network is what training starts from: the mesh hierarchy and ROI size of
        ``config``, initialised from ``config.seed`` (as :func:`pymeshpose.train.task.build_task`
        does). Untrained, so its poses are meaningless: for benchmarks and tests of the pipeline.
        The global torch random state is left as it was.

        Args:
            config: a :class:`pymeshpose.train.TrainConfig` (its model fields: roi_size,
                mesh_vertices, mesh_levels, mesh_factor, seed).
            objects: {obj_id: ObjectModel}, one network each.
            detector: also build a :class:`pymeshpose.models.detector.CenterNetDetector` of the
                default architecture for these objects (fresh weights too).
            device, fuse, **options: as for :meth:`load`.
        """
        from pymeshpose.models.detector import CenterNetDetector
        from pymeshpose.models.factory import build_network, roi_pad

        options.setdefault("pad", roi_pad(config))
        if not objects:
            raise ValueError("objects: expected at least one ObjectModel, got none")
        networks, faces = {}, {}
        with torch.random.fork_rng(devices=[]):
            for obj_id, model in objects.items():
                torch.manual_seed(config.seed)
                net, hierarchy = build_network(model, config)
                net = net.to(device).eval()
                networks[int(obj_id)] = net.fuse_batchnorm() if fuse else net
                faces[int(obj_id)] = level0_faces(hierarchy)
            det = None
            if detector:
                torch.manual_seed(config.seed)
                det = CenterNetDetector(sorted(networks)).to(device).eval()
                det = det.fuse_batchnorm() if fuse else det
        return cls(networks, {int(k): v for k, v in objects.items()}, det, mesh_faces=faces, **options)

    @property
    def framings_per_detection(self) -> int:
        """How many ROI framings :meth:`predict` tries per detection (``roi_scales``, ``roi_shift``)."""
        return len(self.roi_scales) * len(_offsets(self.roi_shift))

    @property
    def obj_ids(self) -> tuple[int, ...]:
        """The objects this estimator has a network for."""
        return tuple(sorted(self._nets))

    def object(self, obj_id: int) -> ObjectModel:
        """The object model of ``obj_id``."""
        return self._net(obj_id).model

    def roi_pad(self, obj_id: int) -> float:
        """The ROI padding factor of the network of ``obj_id`` (the one it was trained with)."""
        return self._net(obj_id).pad

    def mesh_vertices(self, obj_id: int) -> np.ndarray:
        """(V, 3) float64, mm, model frame: the canonical mesh the network of ``obj_id`` reconstructs."""
        return self._net(obj_id).network.canonical.detach().cpu().double().numpy()

    def mesh_faces(self, obj_id: int) -> np.ndarray | None:
        """(F, 3) int64 faces of that mesh, or None when the estimator was built without them."""
        return self._net(obj_id).faces

    def _net(self, obj_id: int) -> _ObjectNet:
        if int(obj_id) not in self._nets:
            raise ValueError(f"obj_id: expected one of {list(self.obj_ids)}, got {obj_id}")
        return self._nets[int(obj_id)]

    # -- inference ------------------------------------------------------------------------------

    def predict(self, image: np.ndarray, K, detections=None) -> list[Pose]:
        """Poses of the detected objects in one image.

        Args:
            image: (H, W, 3) uint8 RGB numpy array.
            K: (3, 3) pinhole intrinsics of the image (numpy or tensor).
            detections: None (run the detector), or boxes in any form of the module docstring.

        Returns:
            One :class:`Pose` per detection of a known object, in detection order ([] for none).

        Raises:
            TypeError: image not an (H, W, 3) uint8 numpy array, detections of an unsupported type.
            ValueError: a wrong image shape, a non-pinhole, singular or non-finite K, malformed
                detections, or detections=None without a detector.
        """
        start = time.perf_counter()
        image = check_rgb_image(image)
        K = check_pinhole(K)
        t_detect = 0.0
        if detections is None:
            if self.detector is None:
                raise ValueError(
                    "detections: this estimator has no detector (its checkpoints hold none); pass "
                    "detections, e.g. [{'obj_id': 1, 'box': (x0, y0, x1, y1)}]"
                )
            t0 = time.perf_counter()
            detections = self.detect(image)
            t_detect = time.perf_counter() - t0
        parsed = [d for d in parse_detections(detections) if d[0] in self._nets]
        poses: list[Pose | None] = [None] * len(parsed)
        timings = {"detect": t_detect, **dict.fromkeys(_STAGES, 0.0)}
        groups = []
        for obj_id in sorted({d[0] for d in parsed}):
            idx = [k for k, d in enumerate(parsed) if d[0] == obj_id]
            groups.append((obj_id, idx, np.stack([parsed[k][1] for k in idx]), [parsed[k][2] for k in idx]))
        for (_, idx, _, _), (found, stage_times) in zip(groups, self._estimate_groups(image, K, groups)):
            for k, pose in zip(idx, found):
                poses[k] = pose
            for name in _STAGES:
                timings[name] += stage_times[name]
        timings["total"] = time.perf_counter() - start
        self.last_timings = timings
        return [p for p in poses if p is not None]

    @staticmethod
    def _silhouette_iou(net: _ObjectNet, R, t, K_roi, mask: np.ndarray) -> float:
        """IoU of ``mask`` (S, S) bool with the object's silhouette rendered in (R, t) through K_roi."""
        vertices, faces = net.silhouette_mesh()
        S = mask.shape[0]
        if not (np.isfinite(R).all() and np.isfinite(t).all()):
            return 0.0
        ids = render(RenderObject(vertices, faces, R, t), K_roi, S, S, outputs=("ids",)).ids >= 0
        union = int(np.count_nonzero(ids | mask))
        return float(np.count_nonzero(ids & mask)) / union if union else 0.0

    def _estimate_groups(self, image, K, groups, framings: bool = True) -> list:
        """``_estimate`` of each (obj_id, idx, boxes, scores) group: in the calling thread, or with
        several objects, ``object_workers`` at a time in the estimator's thread pool. ``framings``:
        try the ROI framings of each box (detections; not the boxes of a track)."""
        threads = torch.get_num_threads()
        workers = min(len(groups), threads if self.object_workers is None else self.object_workers)
        if workers <= 1:
            return [
                self._estimate(image, K, obj_id, boxes, detection_scores=scores, framings=framings)
                for obj_id, _, boxes, scores in groups
            ]
        per_worker = max(1, threads // workers)
        pool = self._thread_pool(workers)
        futures = [
            pool.submit(self._estimate_on_threads, per_worker, image, K, obj_id, boxes, scores, framings)
            for obj_id, _, boxes, scores in groups
        ]
        results = [f.result() for f in futures]
        if any(changed for changed, _ in results):
            # torch.set_num_threads in a worker also set the default that new threads start from
            torch.set_num_threads(threads)
        return [r for _, r in results]

    def _thread_pool(self, workers: int) -> ThreadPoolExecutor:
        # one pool per size, never shut down while the estimator lives: a concurrent predict may
        # still be submitting to a pool of another size (after a thread-count change)
        with self._pool_lock:
            if workers not in self._pools:
                self._pools[workers] = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="pymeshpose-objects")
            return self._pools[workers]

    def _estimate_on_threads(self, threads: int, image, K, obj_id, boxes, scores, framings: bool):
        # intra-op thread counts are per thread (OpenMP's): set once per worker thread and setting
        changed = False
        if torch.get_num_threads() != threads:
            torch.set_num_threads(threads)
            changed = True
        if _core.get_num_threads() != threads:
            _core.set_num_threads(threads)
        return changed, self._estimate(image, K, obj_id, boxes, detection_scores=scores, framings=framings)

    def track(self, frames, K, *, initial_poses: Mapping[int, tuple] | None = None, **settings):
        """Tracks the objects through a sequence of frames of one camera (:mod:`pymeshpose.tracking`).

        The detector runs on the first frame and on every frame where a track is lost (its pose
        fails the self-validation: an empty mask, a reconstruction score below ``min_score`` or
        below ``min_relative_score`` times the track's best so far, a jump of the mask box's size by more
        than ``max_scale_change``, or the object leaving the image); on the other frames each
        object's ROI comes from the box of its mask in the previous frame.

        Args:
            frames: an iterable of (H, W, 3) uint8 RGB frames (read lazily, one at a time), all of
                one size.
            K: (3, 3) intrinsics of the frames.
            initial_poses: optional {obj_id: (R, t)}, poses known just before the first frame: those
                objects start tracked (the first frame's ROI is the box of the model projected in
                that pose, no detection).
            **settings: :class:`pymeshpose.tracking.PoseTracker`'s keyword settings: obj_ids,
                min_score, min_relative_score, min_mask, max_scale_change, redetect_every,
                detection_candidates.

        Returns:
            An iterator of :class:`pymeshpose.tracking.TrackedFrame`, one per frame, as the frames come.

        Raises:
            ValueError: bad K, obj_ids or settings (at once); a frame of another size than the first,
                or no detector where one is needed (when that frame is reached).
        """
        from pymeshpose.tracking import PoseTracker

        tracker = PoseTracker(self, K, **settings)
        for obj_id, (R, t) in (initial_poses or {}).items():
            if int(obj_id) not in tracker.obj_ids:
                raise ValueError(f"initial_poses: expected obj_ids among {list(tracker.obj_ids)}, got {obj_id}")
            tracker.start(obj_id, R, t)
        return tracker.run(frames)

    @torch.inference_mode()
    def detect(self, image: np.ndarray):
        """Runs the detector on one image: a :class:`pymeshpose.models.detector.Detections` (image pixels),
        of the objects the estimator has a network for (all the detector's when it shares none)."""
        if self.detector is None:
            raise ValueError("detector: this estimator has none")
        image = check_rgb_image(image)
        device = next(self.detector.parameters()).device
        x = torch.from_numpy(np.ascontiguousarray(image)).to(device).permute(2, 0, 1)[None].float() / 255.0
        # only the objects this estimator has a network for (a detector may know more)
        known = self.detector.object_ids.tolist()
        wanted = [i for i in known if i in self._nets]
        subset = wanted if 0 < len(wanted) < len(known) else None
        k = self.max_detections
        if self.max_per_object is not None:
            # each object its own best max_per_object, whatever the others score
            k = self.max_per_object * len(subset or known)
        return self.detector.detect(
            x, k=k, score_threshold=self.detector_threshold, obj_ids=subset, k_per_class=self.max_per_object
        )[0]

    @torch.inference_mode()
    def estimate(
        self,
        image: np.ndarray,
        K,
        obj_id: int,
        boxes=None,
        *,
        rois=None,
        detection_scores: Sequence[float | None] | None = None,
        gt_masks=None,
        gt_centroids=None,
    ) -> list[Pose]:
        """Poses of one object from several boxes, run as one batch (what :meth:`predict` does per object).

        Ground-truth priors (the paper's Table 4 ablation) replace the network's intermediate
        outputs: ``gt_masks`` are fed to the GraphCNN instead of the predicted mask and give the
        lifting's box; ``gt_centroids`` replace the decoded centroid (and the heatmap fed to the
        GraphCNN, by a Gaussian of sigma 5 px around them).

        Args:
            image: (H, W, 3) uint8 RGB. K: (3, 3) intrinsics.
            obj_id: the object.
            boxes: (N, 4) (x0, y0, x1, y1) image pixels; the ROIs are :func:`roi_from_box` of them.
            rois: alternatively (N, 4) square ROIs (x0, y0, x1, y1) used as they are (e.g. the
                training crops' :func:`pymeshpose.data.crops.square_roi` of ground-truth boxes);
                the poses' ``box`` is then the ROI.
            detection_scores: optional per-box scores (None entries: no score).
            gt_masks: optional (N, H, W) bool, the object's mask in the image per box.
            gt_centroids: optional (N, 2) float, the projected model origin per box, image pixels.

        Returns:
            N :class:`Pose` objects, in box order.
        """
        poses, self.last_timings = self._estimate(
            image,
            K,
            obj_id,
            boxes,
            rois=rois,
            detection_scores=detection_scores,
            gt_masks=gt_masks,
            gt_centroids=gt_centroids,
        )
        return poses

    @torch.inference_mode()  # thread-local: the pool's threads enter it here
    def _estimate(
        self,
        image,
        K,
        obj_id,
        boxes=None,
        *,
        rois=None,
        detection_scores=None,
        gt_masks=None,
        gt_centroids=None,
        framings: bool = False,
    ) -> tuple[list[Pose], dict[str, float]]:
        # framings: try the estimator's ROI framings of each box and keep the best-scoring pose
        t_start = time.perf_counter()
        image = check_rgb_image(image)
        K = check_pinhole(K)
        net = self._net(obj_id)
        if (boxes is None) == (rois is None):
            raise ValueError("boxes, rois: expected exactly one of them")
        b = np.asarray(boxes if rois is None else rois, dtype=np.float64).reshape(-1, 4)
        n = len(b)
        if n == 0:
            return [], dict.fromkeys(_STAGES + ("total",), 0.0)
        scores = [None] * n if detection_scores is None else list(detection_scores)
        if len(scores) != n:
            raise ValueError(f"detection_scores: expected {n} entries (one per box), got {len(scores)}")
        boxes_given, owner = b, None
        if framings and rois is None and (self.roi_scales != (1.0,) or self.roi_shift > 0):
            b, owner = _framings(b, self.roi_scales, self.roi_shift)
            scores = [scores[i] for i in owner]
            n = len(b)
        rois = np.stack([roi_from_box(x, net.pad) for x in b]) if rois is None else b
        S = net.roi_size
        A = np.stack([roi_matrix(r, S) for r in rois])
        crops = np.stack([crop_roi(image, r, S) for r in rois])
        device = net.network.canonical.device
        # channels-last, as the crops already are: oneDNN runs the localizer's small convolutions and
        # upsamplings faster so (MeshPoseNet 14.8 -> 13.7 ms at batch 1, 1 thread); the outputs differ
        # from an NCHW batch by float rounding only, as between thread counts (bench/fps.py prints both)
        x = torch.from_numpy(crops).to(device).permute(0, 3, 1, 2).float().div_(255.0)
        x = x.contiguous(memory_format=torch.channels_last)
        gt_mask = gt_heatmap = gt_uv = None
        if gt_masks is not None:
            m = np.asarray(gt_masks)
            if m.shape != (n,) + image.shape[:2]:
                raise ValueError(f"gt_masks: expected shape {(n,) + image.shape[:2]}, got {m.shape}")
            cropped = np.stack([crop_roi(mk.astype(np.float32), r, S) >= 0.5 for mk, r in zip(m, rois)])
            gt_mask = torch.from_numpy(cropped[:, None].astype(np.float32)).to(device)
        if gt_centroids is not None:
            c = np.asarray(gt_centroids, dtype=np.float64).reshape(-1, 2)
            if c.shape != (n, 2):
                raise ValueError(f"gt_centroids: expected shape ({n}, 2), got {c.shape}")
            p = np.einsum("bij,bj->bi", A, np.concatenate([c, np.ones((n, 1))], axis=1))
            gt_uv = torch.from_numpy(p[:, :2] / p[:, 2:]).to(device)
            gt_heatmap = gaussian_heatmap(gt_uv.float(), S, 5.0)
        t_crop = time.perf_counter()

        out = net.network(x, gt_mask=gt_mask, gt_heatmap=gt_heatmap)
        t_net = time.perf_counter()
        heatmap = out["heatmaps"][0]
        mask = torch.sigmoid(out["masks"][0]) if gt_mask is None else gt_mask
        uv = decode_centroid(heatmap)[0] if gt_uv is None else gt_uv.to(heatmap.dtype)
        t_centroid = time.perf_counter()

        f64 = torch.float64
        K_roi = torch.from_numpy(A @ K).to(device=device, dtype=f64)
        # the network's float32 rotation is made exactly orthonormal in float64 (|det - 1| ~ 1e-7 otherwise);
        # the predicted mask's box leaves its speckle out (clean_masks), a ground-truth mask's does not
        R_a, R, t = lift_network_outputs(
            out["R_a"],
            uv,
            mask[:, 0],
            K_roi,
            net.hull.to(device),
            self.mask_threshold,
            self.reference_distance,
            self.lift_iterations,
            MASK_MIN_FRACTION if gt_mask is None else 0.0,
        )
        t_lift = time.perf_counter()

        residual = out["residual"].to(f64).cpu().numpy()
        rec = np.exp(-residual / (self.score_alpha * net.diameter))
        uv_img = np.einsum(
            "bij,bj->bi", np.linalg.inv(A), np.concatenate([uv.to(f64).cpu().numpy(), np.ones((n, 1))], axis=1)
        )[:, :2]
        R, t, R_a = R.cpu().numpy(), t.cpu().numpy(), R_a.cpu().numpy()
        masks = mask[:, 0].float().cpu().numpy()
        heatmaps = heatmap[:, 0].float().cpu().numpy()
        meshes = out["mesh"].float().cpu().numpy()
        poses = []
        tiny = np.finfo(np.float64).tiny
        for k in range(n):
            det = 1.0 if scores[k] is None else float(scores[k])
            iou = self._silhouette_iou(net, R[k], t[k], A[k] @ K, masks[k] > self.mask_threshold)
            if self.score == "silhouette":
                score = max(iou, tiny)
            else:
                # exp underflows to 0 for absurd residuals; the score stays in (0, 1]
                score = max(float(rec[k]) * det, tiny) if det > 0 else tiny
            poses.append(
                Pose(
                    obj_id=int(obj_id),
                    R=R[k],
                    t=t[k],
                    score=min(score, 1.0),
                    box=b[k].copy(),
                    roi=rois[k].copy(),
                    centroid=uv_img[k],
                    mask=masks[k],
                    heatmap=heatmaps[k],
                    mesh=meshes[k],
                    R_allo=R_a[k],
                    residual=float(residual[k]),
                    reconstruction_score=float(rec[k]),
                    detection_score=det,
                    roi_image=crops[k],
                    silhouette_iou=iou,
                )
            )
        if owner is not None:
            # each box's best framing, as the box itself
            best = {}
            for k, i in enumerate(owner):
                if i not in best or poses[k].score > poses[best[i]].score:
                    best[i] = k
            poses = [dataclasses.replace(poses[best[i]], box=boxes_given[i].copy()) for i in range(len(boxes_given))]
        timings = {
            "crop": t_crop - t_start,
            "network": t_net - t_crop,
            "centroid": t_centroid - t_net,
            "lift": t_lift - t_centroid,
            "output": time.perf_counter() - t_lift,
            "total": time.perf_counter() - t_start,
        }
        return poses, timings
