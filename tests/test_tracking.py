"""PoseTracker and PoseEstimator.track: the control flow against a scripted estimator, the checks,
and (tests/test_shipped_models.py) real tracking of a rendered sequence with a trained network."""

import numpy as np
import pytest
import torch

from pymeshpose.data.crops import roi_matrix
from pymeshpose.data.demo_object import DEMO_CAMERA, make_demo_object
from pymeshpose.data.sequence import orbit_poses, render_sequence
from pymeshpose.geometry.boxes import square_roi
from pymeshpose.inference import Pose, PoseEstimator
from pymeshpose.tracking import PoseTracker, TrackedFrame, mask_box, projected_box

K = DEMO_CAMERA["K"]
H, W = DEMO_CAMERA["height"], DEMO_CAMERA["width"]
S = 32


def _box_iou(a, b):
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def _box_mask(roi, box):
    """The (S, S) mask of the ROI's pixels inside ``box`` (image pixels)."""
    A = roi_matrix(roi, S)
    (u0, v0, _), (u1, v1, _) = A @ [box[0], box[1], 1.0], A @ [box[2], box[3], 1.0]
    mask = np.zeros((S, S), np.float32)
    cols = (np.arange(S) >= u0) & (np.arange(S) <= u1)
    rows = (np.arange(S) >= v0) & (np.arange(S) <= v1)
    mask[np.ix_(rows, cols)] = 1.0
    return mask


class _Net:
    def __init__(self, hull):
        self.hull = torch.from_numpy(np.array(hull))


class ScriptedEstimator:
    """The part of PoseEstimator a tracker uses, answering from a sequence's ground truth.

    Frame k is recognised by its first pixel's value (k). A box that overlaps the object's true box
    (IoU >= 0.3) in a frame where it is visible gives the true pose with reconstruction score 0.9
    and a mask covering the true box in the ROI (the square ROI of the box, 32 x 32); any other box
    a far pose of score 0.01 with an empty mask. ``overrides`` {frame: {"R", "t", "rec", "mask"}}
    replace parts of what a tracked ROI gives in a frame ("mask": a function of the true mask);
    {("detector", frame): {...}} those of what a detection's box gives. The detector finds the true
    box (score 0.8) where the object is visible. Every call is recorded.
    """

    mask_threshold = 0.5

    def __init__(self, obj, poses, hidden=(), overrides=None, background=None):
        self.obj = obj
        self.poses = poses
        self.hidden = set(hidden)
        self.overrides = overrides or {}
        # {"box": (4,), "frames": set, "rec": float}: the detector also fires on this patch of
        # background in those frames; a ROI there gives a plausible pose (in front, a full mask)
        # that scores ``rec``, in every frame (a tracker that follows it keeps finding it)
        self.background = background
        self.hull = np.asarray(obj.vertices, np.float64)
        self.detector = object()
        self.detect_calls, self.boxes = [], []

    obj_ids = (1,)

    def _net(self, obj_id):
        return _Net(self.hull)

    def object(self, obj_id):
        return self.obj

    def _frame(self, image):
        return int(image[0, 0, 0])

    def _true_box(self, k):
        return projected_box(self.hull, *self.poses[k], K)

    def detect(self, image):
        k = self._frame(image)
        self.detect_calls.append(k)
        found = [] if k in self.hidden else [{"obj_id": 1, "box": self._true_box(k), "score": 0.8}]
        if self.background and k in self.background["frames"]:
            found.append({"obj_id": 1, "box": np.array(self.background["box"], float), "score": 0.9})
        return found

    def _estimate_groups(self, image, K_, groups, framings=True):
        k = self._frame(image)
        out = []
        for obj_id, _, boxes, scores in groups:
            out.append(([self._pose(k, obj_id, box, score) for box, score in zip(boxes, scores)], {}))
        return out

    def _pose(self, k, obj_id, box, score):
        self.boxes.append((k, box.copy()))
        roi = square_roi(box, 1.5)
        good = k not in self.hidden and _box_iou(box, self._true_box(k)) >= 0.3
        R, t = self.poses[k] if good else (np.eye(3), np.array([0.0, 0.0, 1e5]))
        rec = 0.9 if good else 0.01
        mask = _box_mask(roi, self._true_box(k)) if good else np.zeros((S, S), np.float32)
        if not good and self.background and _box_iou(box, self.background["box"]) >= 0.3:
            bb = np.array(self.background["box"], float)
            t = 600.0 * np.linalg.solve(K, [(bb[0] + bb[2]) / 2, (bb[1] + bb[3]) / 2, 1.0])
            rec, mask = self.background["rec"], _box_mask(roi, bb)
        change = self.overrides.get(k if score is None else ("detector", k), {})
        R, t, rec = change.get("R", R), change.get("t", t), change.get("rec", rec)
        if "mask" in change:
            mask = change["mask"](mask)
        det = 1.0 if score is None else score
        return Pose(
            obj_id=obj_id,
            R=R,
            t=t,
            score=rec * det,
            box=box,
            roi=roi,
            centroid=np.zeros(2),
            mask=mask,
            heatmap=np.zeros((S, S), np.float32),
            mesh=np.zeros((1, 3), np.float32),
            R_allo=R,
            residual=1.0,
            reconstruction_score=rec,
            detection_score=det,
            roi_image=np.zeros((S, S, 3), np.uint8),
        )


@pytest.fixture(scope="module")
def sequence():
    obj = make_demo_object(subdivisions=2)
    poses = orbit_poses(40, K, W, H, distance=(500.0, 600.0))
    frames = []
    for k in range(len(poses)):
        f = np.zeros((H, W, 3), np.uint8)
        f[0, 0, 0] = k
        frames.append(f)
    return obj, poses, frames


def test_detects_once_then_follows_the_last_pose(sequence):
    obj, poses, frames = sequence
    est = ScriptedEstimator(obj, poses)
    results = list(PoseTracker(est, K).run(frames))
    assert est.detect_calls == [0]
    assert [r.detected for r in results] == [True] + [False] * 39
    assert [r.sources for r in results] == [["detector"]] + [["track"]] * 39
    for r, (_, t) in zip(results, poses):
        np.testing.assert_allclose(r.pose(1).t, t)
    # the box of frame k is that of frame k-1's mask (its true box, to a mask pixel: ROI / 32), moved
    # by the centre's motion from k-2 to k-1 (none in frame 1, whose track starts at frame 0)
    for (k, box), (_, previous) in zip(est.boxes[1:], est.boxes):
        pixel = 1.5 * max(previous[2] - previous[0], previous[3] - previous[1]) / S
        expected = est._true_box(k - 1)
        if k >= 2:
            a, b = est._true_box(k - 2), est._true_box(k - 1)
            shift = 0.5 * ((b[:2] + b[2:]) - (a[:2] + a[2:]))
            expected = expected + np.concatenate([shift, shift])
        np.testing.assert_allclose(box, expected, atol=3 * pixel + 1e-9)
    assert np.abs(est.boxes[5][1] - est._true_box(5)).max() < np.abs(est.boxes[5][1] - est._true_box(4)).max()


def test_a_hidden_frame_loses_the_track_and_the_detector_recovers_it(sequence):
    obj, poses, frames = sequence
    est = ScriptedEstimator(obj, poses, hidden=[5])
    results = list(PoseTracker(est, K).run(frames))
    assert est.detect_calls == [0, 5, 6]
    assert results[5].lost == (1,) and results[5].detected and results[5].poses == []
    assert results[5].pose(1) is None
    assert results[6].sources == ["detector"] and results[7].sources == ["track"]
    for k in (6, 7, 39):
        np.testing.assert_allclose(results[k].pose(1).R, poses[k][0])


def test_a_detection_on_the_background_where_the_object_hides_starts_no_track(sequence):
    # In the hidden frame the detector fires on the background; the pose there scores 0.05, far
    # below the 0.9 that started the object's track: no track starts on it, so the next frame runs
    # the detector again and finds the object, instead of following the background from then on.
    obj, poses, frames = sequence
    background = {"box": (10.0, 10.0, 40.0, 40.0), "frames": {5}, "rec": 0.05}
    est = ScriptedEstimator(obj, poses, hidden=[5], background=background)
    results = list(PoseTracker(est, K).run(frames))
    assert est.detect_calls == [0, 5, 6]
    assert results[5].sources == ["detector"] and results[5].pose(1).reconstruction_score == 0.05
    assert results[6].sources == ["detector"] and all(r.sources == ["track"] for r in results[7:])
    for k in (6, 7, 39):
        np.testing.assert_allclose(results[k].pose(1).t, poses[k][1])


def test_without_an_earlier_track_a_low_scoring_detection_starts_one(sequence):
    # the comparison needs a track of the object that held; a new sequence (reset) has none
    obj, poses, frames = sequence
    background = {"box": (10.0, 10.0, 40.0, 40.0), "frames": {5}, "rec": 0.05}
    est = ScriptedEstimator(obj, poses, hidden=range(5, 40), background=background)
    tracker = PoseTracker(est, K)
    list(tracker.run(frames[:5]))
    tracker.reset()
    results = list(tracker.run(frames[5:8]))
    assert results[0].sources == ["detector"] and results[1].sources == results[2].sources == ["track"]
    assert est.detect_calls == [0, 5]


@pytest.mark.parametrize("candidates, follows_the_object", [(1, False), (2, True), (3, True)])
def test_of_the_best_detections_the_best_scoring_pose_starts_the_track(sequence, candidates, follows_the_object):
    # In the first frame the detector's best box (0.9) is on the background, whose pose scores 0.05;
    # the object's own box (0.8) gives 0.9. Its best box alone starts a track on the background.
    obj, poses, frames = sequence
    background = {"box": (10.0, 10.0, 40.0, 40.0), "frames": {0}, "rec": 0.05}
    est = ScriptedEstimator(obj, poses, background=background)
    results = list(PoseTracker(est, K, detection_candidates=candidates).run(frames[:6]))
    assert len([k for k, _ in est.boxes if k == 0]) == min(candidates, 2)
    first = results[0].pose(1)
    assert first.reconstruction_score == (0.9 if follows_the_object else 0.05)
    assert first.score == pytest.approx(0.9 * 0.8 if follows_the_object else 0.05 * 0.9)
    if follows_the_object:
        for r, (_, t) in zip(results, poses):
            np.testing.assert_allclose(r.pose(1).t, t)
    assert est.detect_calls == [0]  # the background's pose passes the checks and is followed


def test_a_track_is_held_to_the_best_score_it_has_had(sequence):
    # started at 0.3, it reaches 0.9 in frame 3; 0.2 in frame 4 is above 0.25 x the start (0.075)
    # but below 0.25 x the best (0.225): lost
    obj, poses, frames = sequence
    est = ScriptedEstimator(obj, poses, overrides={("detector", 2): {"rec": 0.3}, 4: {"rec": 0.2}})
    tracker = PoseTracker(est, K)
    assert tracker.step(frames[2]).pose(1).reconstruction_score == 0.3
    assert tracker.step(frames[3]).sources == ["track"]
    r = tracker.step(frames[4])
    assert r.lost == (1,) and est.detect_calls == [2, 4]
    # without the rise it holds
    est = ScriptedEstimator(obj, poses, overrides={("detector", 2): {"rec": 0.3}, 3: {"rec": 0.3}, 4: {"rec": 0.2}})
    tracker = PoseTracker(est, K)
    assert [tracker.step(frames[k]).sources for k in (2, 3, 4)] == [["detector"], ["track"], ["track"]]


def test_redetect_every_runs_the_detector_periodically(sequence):
    obj, poses, frames = sequence
    est = ScriptedEstimator(obj, poses)
    list(PoseTracker(est, K, redetect_every=4).run(frames))
    assert est.detect_calls == list(range(0, 40, 4))


def _scattered(mask):
    out = np.zeros_like(mask)
    rows, cols = np.nonzero(mask)
    out[rows.min(), cols.min()] = out[rows.max(), cols.max()] = 1.0  # two pixels: the same box
    return out


def _grown(factor):
    def grow(mask):
        rows, cols = np.nonzero(mask)
        c, r = cols.mean(), rows.mean()
        hw, hh = factor * (np.ptp(cols) + 1) / 2, factor * (np.ptp(rows) + 1) / 2
        out = np.zeros_like(mask)
        out[max(0, int(r - hh)) : int(r + hh) + 1, max(0, int(c - hw)) : int(c + hw) + 1] = 1.0
        return out

    return grow


@pytest.mark.parametrize(
    "change, lost",
    [
        ({}, False),
        ({"mask": _grown(1.2)}, False),  # the mask box grows 1.2x: kept
        ({"mask": _grown(1.9)}, True),  # 1.9x (> 1.5x) from one frame to the next
        ({"mask": lambda m: np.zeros_like(m)}, True),  # an empty mask: the object is gone
        ({"mask": _scattered}, True),  # a few scattered pixels whose box is the object's
        ({"rec": 0.2}, True),  # below 0.25 x the 0.9 of the detection that started the track
        ({"rec": 0.3}, False),
        ({"t": lambda t: t + np.array([1e4, 0.0, 0.0])}, True),  # the centre leaves the image
        ({"t": lambda t: np.array([0.0, 0.0, np.nan])}, True),
        ({"t": lambda t: -t}, True),  # behind the camera
    ],
)
def test_self_validation_of_a_tracked_pose(sequence, change, lost):
    obj, poses, frames = sequence
    change = dict(change)
    if callable(change.get("t")):
        change["t"] = change["t"](poses[3][1])
    est = ScriptedEstimator(obj, poses, overrides={3: change})
    # min_mask 0: the scattered mask is caught by its area, not by the share of the ROI
    tracker = PoseTracker(est, K, min_mask=0.0)
    assert tracker.step(frames[2]).sources == ["detector"]  # starts the track (score 0.9)
    r = tracker.step(frames[3])
    assert r.lost == ((1,) if lost else ())
    assert r.detected == lost and est.detect_calls == ([2, 3] if lost else [2])
    # after a loss the detector's pose of the same frame is reported
    assert r.sources == (["detector"] if lost else ["track"])


def test_a_mask_below_min_mask_loses_the_track(sequence):
    obj, poses, frames = sequence
    est = ScriptedEstimator(obj, poses, overrides={3: {"mask": _scattered}})
    tracker = PoseTracker(est, K, min_mask=0.02)
    tracker.step(frames[2])
    assert tracker.step(frames[3]).lost == (1,)


def test_mask_box_maps_the_roi_mask_into_the_image():
    mask = np.zeros((S, S), np.float32)
    mask[8:16, 4:28] = 0.9
    mask[30, 30] = 0.9  # speckle: dropped, as the lifting drops it
    roi = np.array([100.0, 50.0, 164.0, 114.0])  # 64 px side: 2 image px per ROI px
    pose = type("P", (), {"mask": mask, "roi": roi})()
    # ROI pixel u is image x = 2 (u + 0.5) + 100: columns 4..27 span x 108..156, rows 8..15 y 66..82
    np.testing.assert_allclose(mask_box(pose), [108.0, 66.0, 156.0, 82.0])
    pose.mask = np.zeros((S, S), np.float32)
    assert mask_box(pose) is None


def test_start_and_reset(sequence):
    obj, poses, frames = sequence
    est = ScriptedEstimator(obj, poses)
    tracker = PoseTracker(est, K)
    tracker.start(1, *poses[2])
    assert tracker.tracked == (1,)
    r = tracker.step(frames[3])
    assert not r.detected and r.index == 0
    tracker.reset()
    assert tracker.tracked == ()
    assert tracker.step(frames[4]).detected


def test_to_dict_is_json():
    import json

    frame = TrackedFrame(index=3, detected=True, lost=(2,), seconds=0.01)
    d = json.loads(json.dumps(frame.to_dict()))
    assert d == {"frame": 3, "detected": True, "lost": [2], "time_s": 0.01, "poses": []}


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"obj_ids": [7]}, "obj_ids"),
        ({"obj_ids": []}, "obj_ids"),
        ({"min_score": -0.1}, "min_score"),
        ({"min_score": 1.5}, "min_score"),
        ({"min_relative_score": 2.0}, "min_relative_score"),
        ({"min_mask": 1.0}, "min_mask"),
        ({"max_scale_change": 1.0}, "max_scale_change"),
        ({"redetect_every": -1}, "redetect_every"),
        ({"redetect_every": True}, "redetect_every"),
        ({"detection_candidates": 0}, "detection_candidates"),
        ({"detection_candidates": 2.5}, "detection_candidates"),
        ({"image_size": (0, 5)}, "image_size"),
    ],
)
def test_bad_settings(sequence, kwargs, match):
    obj, poses, _ = sequence
    with pytest.raises(ValueError, match=match):
        PoseTracker(ScriptedEstimator(obj, poses), K, **kwargs)


def test_bad_inputs(sequence):
    obj, poses, frames = sequence
    est = ScriptedEstimator(obj, poses)
    with pytest.raises(ValueError, match="K"):
        PoseTracker(est, np.eye(2))
    tracker = PoseTracker(est, K, image_size=(H, W))
    with pytest.raises(ValueError, match="expected 640x480|expected"):
        tracker.step(np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(TypeError, match="uint8"):
        tracker.step(frames[0].astype(np.float32))
    with pytest.raises(ValueError, match="in front of the camera"):
        tracker.start(1, np.eye(3), [0.0, 0.0, -100.0])
    with pytest.raises(ValueError, match="obj_id"):
        tracker.start(3, *poses[0])


def test_estimator_track_checks_frame_sizes_and_k(small_demo, fresh_checkpoint, tmp_path):
    dataset_dir, cam = small_demo(tmp_path / "data", 160, 120)
    ckpt = fresh_checkpoint(tmp_path / "fresh.pt", tmp_path / "data", dataset_dir.name, 1)
    est = PoseEstimator.load(ckpt)
    with pytest.raises(ValueError, match="K"):
        est.track([], np.zeros((3, 3)))
    with pytest.raises(ValueError, match="min_score"):
        est.track([], K, min_score=2.0)
    Kc = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1.0]])
    poses = orbit_poses(3, Kc, 160, 120, distance=(400.0, 400.0))
    frames = render_sequence(est.object(1), Kc, 160, 120, poses)
    # the first frame needs the detector, which these checkpoints do not hold
    with pytest.raises(ValueError, match="no detector"):
        next(est.track(frames, Kc))
    # started from a known pose, a fresh network tracks under permissive checks; a frame of
    # another size than the first is an error naming it
    it = est.track(
        frames[:1] + [np.zeros((60, 80, 3), np.uint8)],
        Kc,
        initial_poses={1: poses[0]},
        min_score=1e-300,
        max_scale_change=1e300,
    )
    first = next(it)
    assert first.sources == ["track"] and not first.detected
    with pytest.raises(ValueError, match="frame 1 is 80x60, expected 160x120"):
        next(it)
    with pytest.raises(ValueError, match="initial_poses"):
        est.track(frames, Kc, initial_poses={5: poses[0]})
