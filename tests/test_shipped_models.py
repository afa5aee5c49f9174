"""The model sets shipped in the package: they load offline and keep their measured accuracy.

The figures are those of the shipped files on the 50 real LM-O images of ../shared/data (their model
cards, pymeshpose/weights/lmo/*.md); a fixed model gives fixed numbers, so a change that breaks
inference or the files fails here. The margin allows a detection at the matching threshold to flip
with another CPU's float rounding.
"""

import pytest
import torch

import pymeshpose
from pymeshpose.data.bop import load_camera, load_image
from pymeshpose.models.release import shipped_sets
from pymeshpose.train.detector import evaluate_detector

#: Correct detections per object of the shipped LM-O detector (IoU >= 0.5, score >= 0.3, BOP19
#: targets of the 50 images), as its model card gives them.
LMO_DETECTOR_CORRECT = {1: 22, 5: 0, 6: 7, 8: 7, 9: 43, 10: 3, 11: 3, 12: 41}
LMO_DETECTOR_DETECTIONS = 495


def test_lmo_is_shipped():
    assert "lmo" in shipped_sets()


def test_lmo_detector_loads_offline_and_detects_on_a_real_image(shared_data):
    estimator = pymeshpose.PoseEstimator.load("lmo")
    assert estimator.detector is not None
    assert sorted(int(i) for i in estimator.detector.object_ids) == [1, 5, 6, 8, 9, 10, 11, 12]
    image = load_image(shared_data / "lmo" / "test" / "000002" / "rgb" / "000003.png")
    found = estimator.detect(image)
    assert len(found.boxes) >= 1 and torch.isfinite(found.boxes).all()
    K = load_camera(shared_data / "lmo" / "camera.json")["K"]
    assert len(estimator.predict(image, K)) == sum(int(o) in estimator.obj_ids for o in found.obj_ids)


@pytest.mark.slow
def test_lmo_detector_keeps_its_recall_on_the_real_images(shared_data):
    detector = pymeshpose.PoseEstimator.load("lmo").detector
    result = evaluate_detector(detector, shared_data, "lmo", "test", targets="bop19")
    assert result["all"]["gt"] == 365
    for obj_id, correct in LMO_DETECTOR_CORRECT.items():
        assert abs(result["objects"][obj_id]["tp"] - correct) <= 2, (obj_id, result["objects"][obj_id])
    assert abs(result["all"]["tp"] - sum(LMO_DETECTOR_CORRECT.values())) <= 4, result["all"]
    assert abs(result["all"]["det"] - LMO_DETECTOR_DETECTIONS) <= 4, result["all"]


def test_a_shipped_sets_name_is_a_detector(tmp_path):
    detector = pymeshpose.PoseEstimator.load([], detector="lmo").detector
    assert detector is not None and detector.input_size == (320, 240)
    with pytest.raises(ValueError, match="'nope' is neither a file nor a shipped model set; shipped sets: lmo"):
        pymeshpose.PoseEstimator.load([], detector="nope")
