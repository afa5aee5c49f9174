"""Pose tracking on video: the detector only where the track is lost, else the ROI from the last pose.

:class:`PoseTracker` follows the objects of a :class:`pymeshpose.PoseEstimator` through a sequence
of frames taken by one camera (:meth:`pymeshpose.PoseEstimator.track` runs one over an iterable of
frames). Each object has at most one track (one instance per object, as in LM-O). Per frame:

1. Every tracked object's ROI comes from its pose in the previous frame: the box of the object's
   convex hull projected in that pose (the object's whole extent, where a detector gives the
   visible part), padded into the square ROI as a detection box is (:func:`pymeshpose.geometry.boxes.square_roi`).
   The networks of all tracked objects run as in :meth:`pymeshpose.PoseEstimator.predict`.
2. A tracked pose is kept when it passes the self-validation: its reconstruction score (the
   paper's residual mapped to (0, 1], :mod:`pymeshpose.inference`) is at least ``min_score``, its
   translation is finite and in front of the camera, its projected centre lies in the image, and
   its projected size is within a factor ``max_scale_change`` of the previous frame's (an empty or
   speckled mask gives a far, tiny pose). Otherwise the track is lost.
3. The detector runs on the frame when an object is not tracked: on the first frame, after a
   loss (on the very frame the track is lost) and every ``redetect_every`` frames when that is set.
   An object's best-scoring detection gives its pose for the frame, which starts a track when it
   passes the same self-validation (without the scale test).

A frame's result (:class:`TrackedFrame`) holds the poses found in it, each marked ``"track"`` or
``"detector"``; an object that is neither tracked nor detected has no pose in that frame.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Iterable, Iterator, Sequence

import numpy as np

from pymeshpose._checks import check_pinhole, check_rgb_image
from pymeshpose.models.detections import parse_detections

__all__ = ["PoseTracker", "TrackedFrame", "projected_box"]

#: Where a tracked frame's pose came from.
SOURCES = ("track", "detector")


@dataclass(frozen=True)
class TrackedFrame:
    """The poses of one frame of a track.

    Attributes:
        index: the frame's position in the sequence (0 first).
        poses: the :class:`pymeshpose.inference.Pose` of each object found in the frame, by obj_id.
        sources: per pose (same order), ``"track"`` (ROI from the previous pose) or ``"detector"``.
        detected: whether the detector ran on this frame.
        lost: the objects whose track was lost in this frame (before any detection).
        seconds: wall time spent on the frame (detection, networks, checks).
    """

    index: int
    poses: list = field(default_factory=list)
    sources: list[str] = field(default_factory=list)
    detected: bool = False
    lost: tuple[int, ...] = ()
    seconds: float = 0.0

    def pose(self, obj_id: int):
        """The frame's pose of ``obj_id``, or None when the object was not found in it."""
        for p in self.poses:
            if p.obj_id == int(obj_id):
                return p
        return None

    def to_dict(self) -> dict:
        """JSON-ready: frame, detected, lost, time_s and the poses (``Pose.to_dict`` plus ``source``)."""
        return {
            "frame": int(self.index),
            "detected": bool(self.detected),
            "lost": [int(i) for i in self.lost],
            "time_s": float(self.seconds),
            "poses": [dict(p.to_dict(), source=s) for p, s in zip(self.poses, self.sources)],
        }


def projected_box(points: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray) -> np.ndarray | None:
    """(4,) float64 (x0, y0, x1, y1), image pixels: the box of ``points`` (N, 3, mm, model frame)
    projected in pose (R, t) with K; None when a point is at or behind the camera plane."""
    cam = np.asarray(points, np.float64) @ np.asarray(R, np.float64).T + np.asarray(t, np.float64)
    if not np.isfinite(cam).all() or (cam[:, 2] <= 1e-6).any():
        return None
    uvw = cam @ np.asarray(K, np.float64).T
    uv = uvw[:, :2] / uvw[:, 2:]
    return np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])


class PoseTracker:
    """Tracks the objects of an estimator through the frames of one camera (module docstring).

    Args:
        estimator: a :class:`pymeshpose.PoseEstimator`; it needs a detector unless every object
            is given a starting pose with :meth:`start`.
        K: (3, 3) intrinsics of the frames.
        obj_ids: the objects to track (default: every object the estimator has a network for).
        min_score: the smallest reconstruction score in (0, 1] that keeps a track.
        max_scale_change: > 1, the largest factor by which an object's projected size may change
            from one frame to the next within a track.
        redetect_every: also run the detector every that many frames (0: only when needed); a
            detection replaces a track when its pose scores higher.
        image_size: optional (height, width) every frame must have (e.g. the camera file's).

    Raises:
        ValueError: a bad K, obj_ids the estimator has no network for, or out-of-range settings.
    """

    def __init__(
        self,
        estimator,
        K,
        *,
        obj_ids: Sequence[int] | None = None,
        min_score: float = 0.2,
        max_scale_change: float = 1.5,
        redetect_every: int = 0,
        image_size: tuple[int, int] | None = None,
    ):
        self.estimator = estimator
        self.K = check_pinhole(K)
        known = set(estimator.obj_ids)
        ids = sorted(known) if obj_ids is None else [int(i) for i in obj_ids]
        unknown = sorted(set(ids) - known)
        if unknown or not ids:
            raise ValueError(f"obj_ids: expected ids among {sorted(known)}, got {list(obj_ids or [])}")
        self.obj_ids = tuple(dict.fromkeys(ids))
        if not (0.0 < float(min_score) <= 1.0):
            raise ValueError(f"min_score: expected a value in (0, 1], got {min_score!r}")
        if not (float(max_scale_change) > 1.0 and math.isfinite(float(max_scale_change))):
            raise ValueError(f"max_scale_change: expected a finite factor > 1, got {max_scale_change!r}")
        if isinstance(redetect_every, bool) or not isinstance(redetect_every, int) or redetect_every < 0:
            raise ValueError(f"redetect_every: expected an integer >= 0, got {redetect_every!r}")
        if image_size is not None:
            h, w = (int(x) for x in image_size)
            if h < 1 or w < 1:
                raise ValueError(f"image_size: expected (height, width) >= 1, got {image_size!r}")
            image_size = (h, w)
        self.min_score = float(min_score)
        self.max_scale_change = float(max_scale_change)
        self.redetect_every = int(redetect_every)
        self.image_size = image_size
        self._hull = {i: estimator._net(i).hull.numpy() for i in self.obj_ids}
        self._tracks: dict[int, tuple[np.ndarray, np.ndarray, float]] = {}  # obj_id -> (R, t, box size)
        self._index = 0

    # -- state ----------------------------------------------------------------------------------

    @property
    def tracked(self) -> tuple[int, ...]:
        """The objects with a track going into the next frame."""
        return tuple(sorted(self._tracks))

    def reset(self) -> None:
        """Forgets every track; the next frame is the first of a new sequence."""
        self._tracks.clear()
        self._index = 0

    def start(self, obj_id: int, R, t) -> None:
        """Starts (or replaces) the track of ``obj_id`` at pose (R, t) (model -> camera, mm), e.g.
        a pose known for the frame before the next one."""
        obj_id = int(obj_id)
        if obj_id not in self.obj_ids:
            raise ValueError(f"obj_id: expected one of {list(self.obj_ids)}, got {obj_id}")
        R = np.asarray(R, np.float64).reshape(3, 3)
        t = np.asarray(t, np.float64).reshape(3)
        box = projected_box(self._hull[obj_id], R, t, self.K)
        if box is None:
            raise ValueError(f"t: expected the object in front of the camera, got t = {t.tolist()}")
        self._tracks[obj_id] = (R, t, _size(box))

    # -- frames ---------------------------------------------------------------------------------

    def step(self, image: np.ndarray) -> TrackedFrame:
        """Poses of the tracked objects in the next frame ((H, W, 3) uint8 RGB)."""
        start = time.perf_counter()
        image = check_rgb_image(image)
        if self.image_size is not None and image.shape[:2] != self.image_size:
            raise ValueError(
                f"image: frame {self._index} is {image.shape[1]}x{image.shape[0]}, expected "
                f"{self.image_size[1]}x{self.image_size[0]} (the camera's size)"
            )
        height, width = image.shape[:2]
        found: dict[int, tuple[object, str]] = {}
        lost = []
        tracked = [i for i in self.obj_ids if i in self._tracks]
        groups = []
        for obj_id in tracked:
            R, t, _ = self._tracks[obj_id]
            groups.append((obj_id, [0], projected_box(self._hull[obj_id], R, t, self.K)[None], [None]))
        if groups:
            for (obj_id, _, _, _), (poses, _) in zip(groups, self.estimator._estimate_groups(image, self.K, groups)):
                pose = poses[0]
                size = self._check(pose, height, width, self._tracks[obj_id][2])
                if size is None:
                    lost.append(obj_id)
                    del self._tracks[obj_id]
                else:
                    found[obj_id] = (pose, "track")
                    self._tracks[obj_id] = (pose.R, pose.t, size)
        wanted = [i for i in self.obj_ids if i not in found]
        periodic = self.redetect_every > 0 and self._index % self.redetect_every == 0
        detected = bool(wanted) or periodic
        if detected:
            if self.estimator.detector is None:
                raise ValueError(
                    "estimator: it has no detector, and the objects "
                    f"{wanted or list(self.obj_ids)} have no track; load one (detector=...) or start() the tracks"
                )
            candidates = self.obj_ids if periodic else wanted
            for obj_id, pose in self._detect(image, candidates).items():
                if obj_id in found and pose.reconstruction_score <= found[obj_id][0].reconstruction_score:
                    continue
                found[obj_id] = (pose, "detector")
                size = self._check(pose, height, width, None)
                if size is None:
                    self._tracks.pop(obj_id, None)
                else:
                    self._tracks[obj_id] = (pose.R, pose.t, size)
        order = [i for i in self.obj_ids if i in found]
        frame = TrackedFrame(
            index=self._index,
            poses=[found[i][0] for i in order],
            sources=[found[i][1] for i in order],
            detected=detected,
            lost=tuple(lost),
            seconds=time.perf_counter() - start,
        )
        self._index += 1
        return frame

    def run(self, frames: Iterable[np.ndarray]) -> Iterator[TrackedFrame]:
        """:meth:`step` over ``frames``, one :class:`TrackedFrame` each, as they come."""
        for image in frames:
            yield self.step(image)

    # -- parts ----------------------------------------------------------------------------------

    def _detect(self, image: np.ndarray, obj_ids: Sequence[int]) -> dict:
        """{obj_id: Pose} from each wanted object's best-scoring detection."""
        best: dict[int, tuple[np.ndarray, float | None]] = {}
        for obj_id, box, score in parse_detections(self.estimator.detect(image)):
            if obj_id in obj_ids and (obj_id not in best or (score or 0.0) > (best[obj_id][1] or 0.0)):
                best[obj_id] = (box, score)
        groups = [(i, [0], best[i][0][None], [best[i][1]]) for i in sorted(best)]
        if not groups:
            return {}
        results = self.estimator._estimate_groups(image, self.K, groups)
        return {obj_id: poses[0] for (obj_id, _, _, _), (poses, _) in zip(groups, results)}

    def _check(self, pose, height: int, width: int, previous_size: float | None) -> float | None:
        """The pose's projected size when it passes the self-validation (module docstring), else None."""
        if not (pose.reconstruction_score >= self.min_score):
            return None
        if not (np.isfinite(pose.R).all() and np.isfinite(pose.t).all()):
            return None
        box = projected_box(self._hull[pose.obj_id], pose.R, pose.t, self.K)
        if box is None:
            return None
        c = self.K @ pose.t
        u, v = c[0] / c[2], c[1] / c[2]
        if not (-0.5 <= u <= width - 0.5 and -0.5 <= v <= height - 0.5):
            return None
        size = _size(box)
        if not size > 1.0:
            return None
        if previous_size is not None and max(size / previous_size, previous_size / size) > self.max_scale_change:
            return None
        return size


def _size(box: np.ndarray) -> float:
    """The larger side of a box, pixels."""
    return float(max(box[2] - box[0], box[3] - box[1]))
