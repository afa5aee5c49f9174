"""Pose tracking on video: the detector only where a track is lost, else the ROI from the last frame.

:class:`PoseTracker` follows the objects of a :class:`pymeshpose.PoseEstimator` through a sequence
of frames taken by one camera (:meth:`pymeshpose.PoseEstimator.track` runs one over an iterable of
frames). Each object has at most one track (one instance per object, as in LM-O). Per frame:

1. Every tracked object's box comes from the previous frame: the box of the mask the localizer
   predicted there (mapped from its ROI into the image, speckle dropped as for the lifting), which
   like a detector's box covers the visible object, moved on by the box centre's motion between
   the two frames before (constant velocity); it is padded into the square ROI as a detection box
   is (:func:`pymeshpose.geometry.boxes.square_roi`). The box of the previous pose's
   projected model would follow that pose's errors (a translation error of a few centimetres
   shifts it by a third of a small object's size), the mask's box follows the image. The networks
   of all tracked objects run as in :meth:`pymeshpose.PoseEstimator.predict`.
2. A tracked pose is kept when it passes the self-validation: its predicted mask covers at least
   ``min_mask`` of the ROI (a hidden object leaves it empty); its reconstruction score (the
   paper's residual mapped to (0, 1], :mod:`pymeshpose.inference`) is at least ``min_score`` and
   at least ``min_relative_score`` times the best score the track has had so far (a network's
   residuals have their own scale; a track started on a poor frame, or on something else, is held
   to the best it reached, not to its start); the pose is finite, in front of the camera, and its
   centre projects into the image; and the mask's box is within a factor ``max_scale_change`` of
   the previous frame's in size, its area (in image pixels) within that factor squared (an object
   that disappears leaves a few scattered pixels whose box may still be large). Otherwise the
   track is lost.
3. The detector runs on the frame when an object is not tracked: on the first frame, after a
   loss (on the very frame the track is lost) and every ``redetect_every`` frames when that is set.
   The networks run on each wanted object's ``detection_candidates`` best-scoring detections, and
   the one whose pose scores best (the detection's score times the reconstruction score, whatever
   :attr:`pymeshpose.Pose.score` is) gives the object's pose for the frame: a detector's best box is often on
   something else, and a track started there follows it. That pose starts a track when it passes
   the same checks (without the size change), its score measured against the best score of the
   object's earlier tracks that held for a frame or more: a detector that fires on the background
   where the object is hidden gives a pose that scores far below the object's own, and a track
   started there would follow the background for the rest of the sequence.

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
from pymeshpose.data.crops import roi_matrix
from pymeshpose.geometry.lifting import drop_speckle
from pymeshpose.models.detections import parse_detections

__all__ = ["PoseTracker", "TrackedFrame", "mask_box", "projected_box"]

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
        min_score: the smallest reconstruction score, in [0, 1], that keeps a track (0: no
            absolute floor).
        min_relative_score: in [0, 1], the smallest reconstruction score that keeps a track, as a
            fraction of the best score the track has had; and that starts one, as a fraction of
            the best score of the object's earlier tracks that held.
        min_mask: in [0, 1), the smallest share of the ROI's pixels the predicted mask must cover.
        max_scale_change: > 1, the largest factor by which an object's mask box may change in size
            from one frame to the next within a track.
        redetect_every: also run the detector every that many frames (0: only when needed); a
            detection replaces a track when its pose scores higher.
        detection_candidates: >= 1, how many of an object's best-scoring detections the networks
            run on when the detector runs; the best-scoring pose among them is kept (1: the best
            detection only, the cheapest).
        image_size: optional (height, width) every frame must have (e.g. the camera file's); by
            default the first frame's (K belongs to one frame size).

    Raises:
        ValueError: a bad K, obj_ids the estimator has no network for, or out-of-range settings.
    """

    def __init__(
        self,
        estimator,
        K,
        *,
        obj_ids: Sequence[int] | None = None,
        min_score: float = 0.0,
        min_relative_score: float = 0.25,
        min_mask: float = 0.02,
        max_scale_change: float = 1.5,
        redetect_every: int = 0,
        detection_candidates: int = 3,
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
        for name, value, top in (("min_score", min_score, 1.0), ("min_relative_score", min_relative_score, 1.0)):
            if not (0.0 <= float(value) <= top):
                raise ValueError(f"{name}: expected a value in [0, 1], got {value!r}")
        if not (0.0 <= float(min_mask) < 1.0):
            raise ValueError(f"min_mask: expected a share in [0, 1), got {min_mask!r}")
        if not (float(max_scale_change) > 1.0 and math.isfinite(float(max_scale_change))):
            raise ValueError(f"max_scale_change: expected a finite factor > 1, got {max_scale_change!r}")
        if isinstance(redetect_every, bool) or not isinstance(redetect_every, int) or redetect_every < 0:
            raise ValueError(f"redetect_every: expected an integer >= 0, got {redetect_every!r}")
        if (
            not isinstance(detection_candidates, int)
            or isinstance(detection_candidates, bool)
            or detection_candidates < 1
        ):
            raise ValueError(f"detection_candidates: expected an integer >= 1, got {detection_candidates!r}")
        if image_size is not None:
            h, w = (int(x) for x in image_size)
            if h < 1 or w < 1:
                raise ValueError(f"image_size: expected (height, width) >= 1, got {image_size!r}")
            image_size = (h, w)
        self.min_score = float(min_score)
        self.min_relative_score = float(min_relative_score)
        self.min_mask = float(min_mask)
        self.max_scale_change = float(max_scale_change)
        self.redetect_every = int(redetect_every)
        self.detection_candidates = int(detection_candidates)
        self.image_size = image_size
        self._given_size = image_size
        self._hull = {i: estimator._net(i).hull.numpy() for i in self.obj_ids}
        self._tracks: dict[int, _Track] = {}
        self._seen: dict[int, tuple[int, np.ndarray]] = {}  # obj_id -> (frame, its mask box there)
        self._reference: dict[int, float] = {}  # obj_id -> best start score of its tracks that held
        self._index = 0

    # -- state ----------------------------------------------------------------------------------

    @property
    def tracked(self) -> tuple[int, ...]:
        """The objects with a track going into the next frame."""
        return tuple(sorted(self._tracks))

    def reset(self) -> None:
        """Forgets every track; the next frame is the first of a new sequence."""
        self._tracks.clear()
        self._seen.clear()
        self._reference.clear()
        self._index = 0
        self.image_size = self._given_size

    def start(self, obj_id: int, R, t) -> None:
        """Starts (or replaces) the track of ``obj_id`` at pose (R, t) (model -> camera, mm), e.g.
        a pose known for the frame before the next one."""
        obj_id = int(obj_id)
        if obj_id not in self.obj_ids:
            raise ValueError(f"obj_id: expected one of {list(self.obj_ids)}, got {obj_id}")
        R = np.asarray(R, np.float64).reshape(3, 3)
        t = np.asarray(t, np.float64).reshape(3)
        box = projected_box(self._hull[obj_id], R, t, self.K)
        if box is None or not np.isfinite(R).all():
            raise ValueError(f"t: expected the object in front of the camera, got t = {t.tolist()}")
        # no mask yet: the first ROI is the projected model's box; the first frame sets the score
        self._tracks[obj_id] = _Track(box, None, None)

    # -- frames ---------------------------------------------------------------------------------

    def step(self, image: np.ndarray) -> TrackedFrame:
        """Poses of the tracked objects in the next frame ((H, W, 3) uint8 RGB)."""
        start = time.perf_counter()
        image = check_rgb_image(image)
        if self.image_size is None:
            self.image_size = tuple(image.shape[:2])
        elif image.shape[:2] != self.image_size:
            whose = "the camera's" if self._given_size is not None else "the first frame's"
            raise ValueError(
                f"image: frame {self._index} is {image.shape[1]}x{image.shape[0]}, expected "
                f"{self.image_size[1]}x{self.image_size[0]} ({whose} size)"
            )
        height, width = image.shape[:2]
        found: dict[int, tuple[object, str]] = {}
        lost = []
        tracked = [i for i in self.obj_ids if i in self._tracks]
        groups = [(obj_id, [0], self._tracks[obj_id].predicted()[None], [None]) for obj_id in tracked]
        if groups:
            for (obj_id, _, _, _), (poses, _) in zip(
                groups, self.estimator._estimate_groups(image, self.K, groups, framings=False)
            ):
                track = self._tracks.pop(obj_id)
                kept = self._check(poses[0], height, width, track)
                if kept is None:
                    lost.append(obj_id)
                else:
                    found[obj_id] = (poses[0], "track")
                    # the best score the track has had: one that started on a poor frame rises
                    rec = poses[0].reconstruction_score
                    ref = rec if track.score is None else max(track.score, rec)
                    self._tracks[obj_id] = _Track(kept[0], ref, kept[1], track.box)
                    # a track that held: the best score of such tracks is what this object scores
                    self._reference[obj_id] = max(ref, self._reference.get(obj_id, ref))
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
                kept = self._check(pose, height, width, None)
                ref = self._reference.get(obj_id)
                if ref is not None and not pose.reconstruction_score >= self.min_relative_score * ref:
                    kept = None  # far below the tracks this object held: not the object
                self._tracks.pop(obj_id, None)
                if kept is not None:
                    # the object's box in the frame before, if it was seen there, gives the motion
                    frame, before = self._seen.get(obj_id, (-1, None))
                    before = before if frame == self._index - 1 else None
                    self._tracks[obj_id] = _Track(kept[0], pose.reconstruction_score, kept[1], before)
        for obj_id, track in self._tracks.items():
            self._seen[obj_id] = (self._index, track.box)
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
        """{obj_id: Pose}: of each wanted object's ``detection_candidates`` best-scoring detections,
        the one whose pose scores best (detection and reconstruction scores together)."""
        found: dict[int, list[tuple[np.ndarray, float | None]]] = {}
        for obj_id, box, score in parse_detections(self.estimator.detect(image)):
            if obj_id in obj_ids:
                found.setdefault(obj_id, []).append((box, score))
        groups = []
        for obj_id in sorted(found):
            ranked = sorted(found[obj_id], key=lambda d: -(d[1] or 0.0))[: self.detection_candidates]
            groups.append((obj_id, list(range(len(ranked))), np.stack([b for b, _ in ranked]), [s for _, s in ranked]))
        if not groups:
            return {}
        results = self.estimator._estimate_groups(image, self.K, groups)
        # the criterion the tracking figures of docs/usage.md were measured with, whatever the
        # estimator's Pose.score is (the silhouette score chose no better there)
        return {
            obj_id: max(poses, key=lambda p: p.detection_score * p.reconstruction_score)
            for (obj_id, _, _, _), (poses, _) in zip(groups, results)
        }

    def _check(self, pose, height: int, width: int, track: _Track | None) -> tuple[np.ndarray, float] | None:
        """(the box of the pose's mask in the image, the next frame's ROI box; the mask's area in
        image pixels) when the pose passes the self-validation (module docstring; ``track``: the
        track it continues, None for a detection), else None."""
        rec = pose.reconstruction_score
        if not (rec >= self.min_score):
            return None
        if track is not None and track.score is not None and not rec >= self.min_relative_score * track.score:
            return None
        if not (np.isfinite(pose.R).all() and np.isfinite(pose.t).all()) or not pose.t[2] > 0:
            return None
        c = self.K @ pose.t
        u, v = c[0] / c[2], c[1] / c[2]
        if not (-0.5 <= u <= width - 0.5 and -0.5 <= v <= height - 0.5):
            return None
        box = mask_box(pose, self.estimator.mask_threshold)
        share = float((pose.mask > self.estimator.mask_threshold).mean())
        if box is None or not share >= self.min_mask:
            return None
        area = share * float(pose.roi[2] - pose.roi[0]) * float(pose.roi[3] - pose.roi[1])
        if track is not None:
            ratio = _size(box) / _size(track.box)
            if max(ratio, 1.0 / ratio) > self.max_scale_change:
                return None
            if track.area is not None:
                ratio = area / track.area
                if max(ratio, 1.0 / ratio) > self.max_scale_change**2:
                    return None
        return box, area


@dataclass(frozen=True)
class _Track:
    box: np.ndarray  # the ROI box of the next frame, image pixels
    score: float | None  # the best reconstruction score of the track's frames (None: none yet)
    area: float | None  # the mask's area in the last frame, image pixels
    before: np.ndarray | None = None  # the box of the frame before that, for the motion

    def predicted(self) -> np.ndarray:
        """The box in the next frame: the last box moved by its centre's last motion (none without
        a frame before)."""
        if self.before is None:
            return self.box
        shift = 0.5 * ((self.box[:2] + self.box[2:]) - (self.before[:2] + self.before[2:]))
        return self.box + np.concatenate([shift, shift])


def mask_box(pose, threshold: float = 0.5) -> np.ndarray | None:
    """(4,) float64 (x0, y0, x1, y1), image pixels: the box of the pose's predicted mask (``mask >
    threshold`` without its speckle, as the lifting measures it), mapped from the pose's ROI into the
    image; None when the mask is empty."""
    m = drop_speckle(np.asarray(pose.mask, np.float32)[None], threshold)[0] > threshold
    rows, cols = np.flatnonzero(m.any(axis=1)), np.flatnonzero(m.any(axis=0))
    if rows.size == 0:
        return None
    back = np.linalg.inv(roi_matrix(pose.roi, m.shape[0]))
    (x0, y0, _), (x1, y1, _) = back @ [cols[0] - 0.5, rows[0] - 0.5, 1.0], back @ [cols[-1] + 0.5, rows[-1] + 0.5, 1.0]
    return np.array([x0, y0, x1, y1])


def _size(box: np.ndarray) -> float:
    """The larger side of a box, pixels."""
    return float(max(box[2] - box[0], box[3] - box[1]))
