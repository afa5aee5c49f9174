"""evaluate_detector against BOP19 targets, with a detector that answers from the ground truth."""

import json

import numpy as np
import pytest
import torch
from torch import nn

from pymeshpose.cli.eval import main as eval_main
from pymeshpose.data.bop import BopDataset
from pymeshpose.eval import detection_table
from pymeshpose.geometry.boxes import bop_to_corners
from pymeshpose.models.detector import Detections
from pymeshpose.train.detector import evaluate_detector


class OracleDetector(nn.Module):
    """Returns given boxes per image, in the order images are visited."""

    def __init__(self, object_ids, per_image):
        super().__init__()
        self.register_buffer("object_ids", torch.tensor(object_ids))
        self.weight = nn.Parameter(torch.zeros(1))
        self.input_size = (320, 240)
        self.per_image = list(per_image)

    def detect(self, x, k=20, score_threshold=0.3):
        boxes, ids = self.per_image.pop(0)
        n = len(ids)
        return [
            Detections(
                torch.tensor(boxes, dtype=torch.float32).reshape(n, 4),
                torch.linspace(0.9, 0.5, n) if n else torch.zeros(0),
                torch.tensor(ids, dtype=torch.int64).reshape(n),
            )
        ]


def _answers(shared_data, max_images, extra_false=True, drop_obj=None):
    """Per image (in the order evaluate_detector visits them): every annotated instance's visible box
    (targets and the barely visible ones), minus drop_obj's, plus one box where nothing is."""
    targets = BopDataset(shared_data, "lmo", "test", targets="bop19")
    keys = sorted(targets.image_keys)[:max_images]
    wanted = {(i.scene_id, i.im_id, i.inst_id) for i in targets}
    answers, expected = [], {"targets": 0, "non_targets": 0, "dropped": 0}
    for key in keys:
        img = targets.image(*key)
        boxes, ids = [], []
        for inst in img.instances:
            if inst.bbox_visib is None or inst.bbox_visib[2] <= 0 or inst.bbox_visib[3] <= 0:
                continue
            target = (img.scene_id, img.im_id, inst.inst_id) in wanted
            if inst.obj_id == drop_obj:
                expected["dropped"] += target
                continue
            boxes.append(bop_to_corners(inst.bbox_visib))
            ids.append(inst.obj_id)
            expected["targets" if target else "non_targets"] += 1
        if extra_false:
            boxes.append(np.array([0.0, 0.0, 5.0, 5.0]))
            ids.append(1)
        answers.append((np.array(boxes).reshape(-1, 4), ids))
    return answers, expected, len(keys)


def test_bop19_targets_recall_precision_and_ignored_instances(shared_data):
    ids = [1, 5, 6, 8, 9, 10, 11, 12]
    answers, exp, n = _answers(shared_data, 50, drop_obj=9)
    result = evaluate_detector(OracleDetector(ids, answers), shared_data, "lmo", "test", targets="bop19")
    assert result["images"] == n == 50 and result["targets"] == "bop19"
    assert result["all"]["gt"] == 365
    # every target but the duck's is found; detections of barely visible instances are ignored;
    # the one empty box per image counts against precision
    assert result["all"]["tp"] == exp["targets"] == 365 - 47
    assert result["all"]["det"] == exp["targets"] + n
    assert result["objects"][9]["recall"] == 0.0 and result["objects"][5]["recall"] == 1.0
    assert result["objects"][1]["det"] == result["objects"][1]["tp"] + n
    assert result["all"]["precision"] == pytest.approx(exp["targets"] / (exp["targets"] + n))
    assert exp["non_targets"] >= 1  # the test data has barely visible instances, so the rule was used


def test_without_targets_the_visible_instances_are_the_ground_truth(shared_data):
    ids = [1, 5, 6, 8, 9, 10, 11, 12]
    answers, exp, n = _answers(shared_data, 5, extra_false=False)
    result = evaluate_detector(OracleDetector(ids, answers), shared_data, "lmo", "test", max_images=5)
    visible = sum(
        1
        for k in sorted(BopDataset(shared_data, "lmo", "test").image_keys)[:5]
        for i in BopDataset(shared_data, "lmo", "test").image(*k).instances
        if i.visib_fract >= 0.1
    )
    assert result["targets"] is None and result["all"]["gt"] == visible
    assert result["all"]["tp"] == visible and result["all"]["recall"] == 1.0


def test_detection_table_rows():
    result = {
        "objects": {
            1: {"gt": 4, "det": 5, "tp": 3, "recall": 0.75, "precision": 0.6},
            5: {"gt": 2, "det": 0, "tp": 0, "recall": 0.0, "precision": float("nan")},
        },
        "all": {"gt": 6, "det": 5, "tp": 3, "recall": 0.5, "precision": 0.6},
    }
    lines = detection_table(result, {1: "ape"}).splitlines()
    assert lines[2] == "| 1 ape | 4 | 5 | 3 | 75.00 | 60.00 |"
    assert lines[3] == "| 5 | 2 | 0 | 0 | 0.00 | - |"
    assert lines[4] == "| **all** | 6 | 5 | 3 | 50.00 | 60.00 |"


def test_eval_command_evaluates_a_detector_alone(shared_data, tmp_path, capsys):
    from pymeshpose.models.detector import CenterNetDetector

    det = CenterNetDetector([1, 5])
    torch.save(
        {"detector": {"object_ids": [1, 5], "input_size": [320, 240], "state_dict": det.state_dict()}},
        tmp_path / "det.pt",
    )
    out = tmp_path / "ev"
    code = eval_main(
        [
            "--detector",
            str(tmp_path / "det.pt"),
            "--bop-root",
            str(shared_data),
            "--dataset",
            "lmo",
            "--out",
            str(out),
            "--max-images",
            "2",
        ]
    )
    assert code == 0
    report = json.loads((out / "detector.json").read_text())
    assert report["images"] == 2 and report["targets"] == "bop19"
    assert set(report["objects"]) == {"1", "5"}
    assert "| 1 ape |" in (out / "detector.md").read_text() and "| 1 ape |" in capsys.readouterr().out
    assert eval_main(["--bop-root", str(shared_data), "--dataset", "lmo", "--out", str(out)]) == 2
    assert "--checkpoint: give the pose networks" in capsys.readouterr().err
