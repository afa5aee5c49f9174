"""The model sets shipped in the package: they load offline and keep their measured accuracy.

The figures are those of the shipped files on the 50 real LM-O images of ../shared/data (their model
cards, pymeshpose/weights/lmo/*.md); a fixed model gives fixed numbers, so a change that breaks
inference or the files fails here. The margin allows a detection at the matching threshold to flip
with another CPU's float rounding.
"""

import numpy as np
import pytest
import torch

import pymeshpose
from pymeshpose.data.bop import load_camera, load_image
from pymeshpose.models.release import shipped_sets
from pymeshpose.train.detector import evaluate_detector

#: Correct detections per object of the shipped LM-O detector (IoU >= 0.5, score >= 0.3, BOP19
#: targets of the 50 images), as its model card gives them.
#: The shipped detectors on the 50 real images (their model cards): {set: (correct detections per
#: object, detections at score 0.3)}.
LMO_DETECTORS = {
    "lmo": ({1: 22, 5: 0, 6: 7, 8: 7, 9: 43, 10: 3, 11: 3, 12: 41}, 495),
    "lmo-large": ({1: 26, 5: 2, 6: 6, 8: 22, 9: 40, 10: 1, 11: 6, 12: 44}, 638),
}


def test_lmo_is_shipped():
    assert {"lmo", "lmo-large"} <= set(shipped_sets())


def test_lmo_detector_loads_offline_and_detects_on_a_real_image(shared_data):
    estimator = pymeshpose.PoseEstimator.load("lmo")
    assert estimator.detector is not None
    assert sorted(int(i) for i in estimator.detector.object_ids) == [1, 5, 6, 8, 9, 10, 11, 12]
    image = load_image(shared_data / "lmo" / "test" / "000002" / "rgb" / "000003.png")
    # the detector alone finds the objects of all its classes; the estimator those it has a network for
    found = pymeshpose.PoseEstimator.load([], detector="lmo").detect(image)
    assert len(found.boxes) >= 1 and torch.isfinite(found.boxes).all()
    own = estimator.detect(image)
    assert set(own.obj_ids.tolist()) <= set(estimator.obj_ids)
    K = load_camera(shared_data / "lmo" / "camera.json")["K"]
    assert len(estimator.predict(image, K)) == len(own.boxes)


def test_max_per_object_keeps_each_objects_best_detections(shared_data):
    image = load_image(shared_data / "lmo" / "test" / "000002" / "rgb" / "000003.png")
    every = pymeshpose.PoseEstimator.load([], detector="lmo", detector_threshold=0.02, max_detections=100).detect(image)
    capped = pymeshpose.PoseEstimator.load(
        [], detector="lmo", detector_threshold=0.02, max_detections=100, max_per_object=2
    ).detect(image)
    ids = every.obj_ids.tolist()
    assert max(ids.count(i) for i in set(ids)) > 2, "the test needs an object detected more than twice"
    expected = [k for k, i in enumerate(ids) if ids[:k].count(i) < 2]
    assert capped.obj_ids.tolist() == [ids[k] for k in expected]
    torch.testing.assert_close(capped.boxes, every.boxes[expected])
    torch.testing.assert_close(capped.scores, every.scores[expected])


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(LMO_DETECTORS))
def test_lmo_detectors_keep_their_recall_on_the_real_images(shared_data, name):
    correct, detections = LMO_DETECTORS[name]
    detector = pymeshpose.PoseEstimator.load([], detector=name).detector
    result = evaluate_detector(detector, shared_data, "lmo", "test", targets="bop19")
    assert result["all"]["gt"] == 365
    for obj_id, tp in correct.items():
        assert abs(result["objects"][obj_id]["tp"] - tp) <= 2, (obj_id, result["objects"][obj_id])
    assert abs(result["all"]["tp"] - sum(correct.values())) <= 4, result["all"]
    assert abs(result["all"]["det"] - detections) <= 4, result["all"]


def test_a_shipped_sets_name_is_a_detector(tmp_path):
    detector = pymeshpose.PoseEstimator.load([], detector="lmo").detector
    assert detector is not None and detector.input_size == (320, 240)
    with pytest.raises(ValueError, match="'nope' is neither a file nor a shipped model set; shipped sets: lmo"):
        pymeshpose.PoseEstimator.load([], detector="nope")


#: The shipped LM-O pose networks on the 50 real images (their model cards): {obj_id: {row:
#: (ADD(-S)-correct, 2D-projection-correct instances, mean rotation error in degrees)}}; rows: GT
#: boxes, the lmo detector, it searched wider, the lmo-large detector searched wider.
LMO_POSE_FIGURES = {
    1: {"gt": (1, 16, 28.6), "detector": (1, 10, 57.7), "search": (2, 15, 60.1), "search-large": (4, 18, 43.1)},
    6: {"gt": (5, 12, 30.7), "detector": (0, 3, 67.1), "search": (2, 12, 57.4)},
    9: {"gt": (3, 8, 65.3), "detector": (4, 6, 66.6), "search": (4, 9, 70.0), "search-large": (5, 11, 67.3)},
    11: {"gt": (6, 3, 43.4), "detector": (2, 0, 51.1), "search": (2, 0, 53.6)},
}

#: The wider search of the model cards: detections down to 0.1, 5 per object, 15 ROI framings each.
WIDE_SEARCH = {"detector_threshold": 0.1, "max_per_object": 5, "roi_shift": 0.08, "roi_scales": (0.9, 1.0, 1.15)}


def _evaluate_shipped(shared_data, tmp_path, obj_id, boxes):
    from pymeshpose.cli.eval import evaluate_checkpoints
    from pymeshpose.models.release import resolve_checkpoints

    # the object's network alone (and the set's detector): the other networks would run for nothing
    (path,) = [p for p in resolve_checkpoints("lmo")[0] if p.name == f"obj_{obj_id:06d}.pt"]
    options = WIDE_SEARCH if boxes.startswith("search") else {}
    detector = "lmo-large" if boxes == "search-large" else "lmo"
    estimator = pymeshpose.PoseEstimator.load(
        [path], models_dir=shared_data / "lmo" / "models", detector=detector, **options
    )
    result = evaluate_checkpoints(
        estimator,
        shared_data,
        "lmo",
        tmp_path / boxes,
        obj_ids=[obj_id],
        boxes="gt" if boxes == "gt" else "detector",
        pictures=0,
        progress=False,
    )
    return result["evaluation"].per_object[obj_id]


@pytest.mark.slow
@pytest.mark.parametrize("obj_id, boxes", [(o, row) for o in sorted(LMO_POSE_FIGURES) for row in LMO_POSE_FIGURES[o]])
def test_lmo_pose_networks_keep_their_accuracy_on_the_real_images(shared_data, tmp_path, obj_id, boxes):
    add, proj, rot = LMO_POSE_FIGURES[obj_id][boxes]
    m = _evaluate_shipped(shared_data, tmp_path, obj_id, boxes)
    n = m["count"]
    assert abs(round(m["add_recall"] * n) - add) <= 2, m
    assert abs(round(m["proj_recall"] * n) - proj) <= 2, m
    assert abs(m["mean_rot_deg"] - rot) <= 3.0, m


def test_lmo_pose_network_predicts_on_a_real_image(shared_data):
    estimator = pymeshpose.PoseEstimator.load("lmo")
    assert set(LMO_POSE_FIGURES) <= set(estimator.obj_ids)
    image = load_image(shared_data / "lmo" / "test" / "000002" / "rgb" / "000003.png")
    K = load_camera(shared_data / "lmo" / "camera.json")["K"]
    # the ape's visible box in this image (scene_gt_info.json: mostly occluded); it is 1113 mm away
    poses = estimator.predict(image, K, [{"obj_id": 1, "bbox": [401, 164, 20, 33]}])
    assert len(poses) == 1 and 0 < poses[0].score <= 1 and 500 < poses[0].t[2] < 3000
    x0, y0, x1, y1 = poses[0].roi
    assert x0 <= poses[0].centroid[0] <= x1 and y0 <= poses[0].centroid[1] <= y1


def test_the_lmo_ape_tracks_a_rendered_sequence_and_recovers_after_a_hidden_frame(shared_data):
    """The shipped ape network and detector on 24 rendered frames of a moving ape (a background
    photograph behind it) with the ape hidden in frame 12: tracked without the detector, the track
    lost on the hidden frame, and the ape found again just after (measured: all of frames 1-11
    tracked, frame 12 lost with no pose, found again in frame 13; rotation errors 5-32 deg, median 14)."""
    import cv2

    from pymeshpose.data.objects import ObjectModel
    from pymeshpose.data.sequence import orbit_poses, render_sequence
    from pymeshpose.data.synth import list_images
    from pymeshpose.metrics.pose_error import rotation_error_deg

    models = shared_data / "lmo" / "models"
    estimator = pymeshpose.PoseEstimator.load("lmo", models_dir=models)
    K = load_camera(shared_data / "lmo" / "camera.json")["K"]
    background = cv2.resize(load_image(list_images(shared_data / "backgrounds")[3]), (640, 480))
    poses = orbit_poses(24, K, 640, 480, distance=(600.0, 800.0), elevation_deg=(30.0, 45.0), azimuth_deg=(0.0, 60.0))
    frames = render_sequence(ObjectModel.from_bop(models, 1), K, 640, 480, poses, background, hidden=[12])
    results = list(estimator.track(frames, K, obj_ids=[1]))
    assert results[0].detected and results[0].sources == ["detector"]
    assert sum(r.sources == ["track"] for r in results[1:12]) >= 8
    hidden = results[12]
    assert hidden.lost == (1,) and hidden.detected and "track" not in hidden.sources
    assert any(r.pose(1) is not None for r in results[13:16])
    errors = [
        float(rotation_error_deg(R, r.pose(1).R))
        for r, (R, _) in zip(results, poses)
        if r.pose(1) is not None and r.index != 12
    ]
    assert len(errors) >= 18 and np.median(errors) < 30.0
