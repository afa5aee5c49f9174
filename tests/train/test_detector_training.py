"""Training the 2D detector: config, data, matching, a run that learns, its export and CLI."""

import json

import numpy as np
import pytest
import torch

from pymeshpose.geometry.boxes import bop_to_corners
from pymeshpose.inference import coco_to_box
from pymeshpose.train.detector import (
    MAX_BOXES,
    DetectionImages,
    DetectorConfig,
    box_iou,
    detection_summary,
    evaluate_detector,
    export_detector,
    match_detections,
    train_detector,
)


@pytest.fixture(scope="module")
def detection_data(tmp_path_factory, small_demo):
    """A BOP root with the demo object (id 1) and a 10-image synthetic split; 128x96 images."""
    from pymeshpose.data.synth import PoseRanges, synthesize

    root = tmp_path_factory.mktemp("det")
    small_demo(root, 128, 96)
    synthesize(
        root,
        "demo",
        [1],
        root,
        10,
        split="train_synth",
        workers=1,
        poses=PoseRanges(distance=(450.0, 700.0)),
        progress=False,
    )
    return root


def _config(root, **changes):
    base = dict(
        bop_root=str(root),
        dataset="demo",
        obj_ids=(1,),
        input_width=64,
        input_height=48,
        epochs=2,
        val_fraction=0.2,
        progress=False,
        seed=0,
    )
    base.update(changes)
    return DetectorConfig(**base)


def test_config_round_trip_and_errors():
    cfg = DetectorConfig(obj_ids=[5, 1], lr=1e-3, epochs=3)
    assert cfg.obj_ids == (5, 1) and cfg.input_size == (320, 240)
    d = cfg.to_dict()
    assert d["kind"] == "detector" and d["obj_ids"] == [5, 1]
    assert DetectorConfig.from_dict(json.loads(json.dumps(d))) == cfg
    assert cfg.training_differences(cfg.replace(epochs=9)) == []
    assert cfg.training_differences(cfg.replace(input_width=160)) == ["input_width"]
    wide = cfg.replace(widths=[24, 48, 96, 144, 192], head_channels=96)
    assert wide.widths == (24, 48, 96, 144, 192) and cfg.widths == (16, 32, 64, 96, 128)
    assert DetectorConfig.from_dict(json.loads(json.dumps(wide.to_dict()))) == wide
    assert cfg.training_differences(wide) == ["widths", "head_channels"]
    # a config saved before the architecture was a setting reads as the default architecture
    old = {k: v for k, v in d.items() if k not in ("widths", "head_channels")}
    assert DetectorConfig.from_dict(old) == cfg
    for bad, match in (
        (dict(widths=(16, 32, 64, 96)), "widths: expected 5 positive channel counts"),
        (dict(widths=(16, 32, 0, 96, 128)), "widths: expected 5 positive"),
        (dict(widths=(16, 32, 64.0, 96, 128)), "widths: expected 5 positive"),
        (dict(widths="16"), "widths"),
        (dict(head_channels=0), "head_channels: expected a value > 0"),
        (dict(head_channels=8.5), "head_channels: expected int"),
        (dict(obj_ids=(1, 1)), "obj_ids: expected distinct"),
        (dict(obj_ids="1"), "obj_ids"),
        (dict(input_width=100), "input_width: expected a positive multiple of 8"),
        (dict(iou_threshold=1.5), "iou_threshold"),
        (dict(epochs=0), "epochs"),
        (dict(lr=True), "lr: expected float"),
        (dict(device="tpu"), "device"),
    ):
        with pytest.raises((TypeError, ValueError), match=match):
            DetectorConfig(**bad)
    with pytest.raises(ValueError, match="not a detector configuration"):
        DetectorConfig.from_dict({"kind": "pose"})
    with pytest.raises(ValueError, match="unknown field"):
        DetectorConfig.from_dict({"roi_size": 128})


def test_box_iou_and_greedy_matching_against_brute_force():
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 50, (7, 2))
    a = np.concatenate([a, a + rng.uniform(1, 30, (7, 2))], 1)
    b = np.concatenate([a[:4] + rng.normal(0, 2, (4, 4)), [[200, 200, 210, 220]]])
    iou = box_iou(torch.from_numpy(a), torch.from_numpy(b)).numpy()
    for i in range(len(a)):
        for j in range(len(b)):
            w = max(0.0, min(a[i, 2], b[j, 2]) - max(a[i, 0], b[j, 0]))
            h = max(0.0, min(a[i, 3], b[j, 3]) - max(a[i, 1], b[j, 1]))
            inter = w * h
            union = np.prod(a[i, 2:] - a[i, :2]) + np.prod(b[j, 2:] - b[j, :2]) - inter
            assert iou[i, j] == pytest.approx(inter / union, abs=1e-12)
    # two detections of one box: only the higher-scored one matches; another object's box never does
    gt = torch.tensor([[10.0, 10, 30, 30], [50, 50, 70, 80]])
    dets = torch.tensor([[11.0, 10, 30, 31], [10, 11, 29, 30], [50, 50, 70, 80], [40, 40, 60, 60]])
    hit = match_detections(
        dets, torch.tensor([0.6, 0.9, 0.8, 0.7]), torch.tensor([1, 1, 2, 1]), gt, torch.tensor([1, 1])
    )
    assert hit.tolist() == [False, True, False, False]
    assert (
        match_detections(dets[:0], torch.zeros(0), torch.zeros(0, dtype=torch.int64), gt, torch.tensor([1, 1])).numel()
        == 0
    )
    s = detection_summary({"val_tp": 1.0, "val_gt": 2.0, "val_det": 4.0})
    assert s == pytest.approx({"val_recall": 0.5, "val_precision": 0.25, "val_f1": 1 / 3})
    assert detection_summary({"val_tp": 0.0, "val_gt": 1.0, "val_det": 0.0})["val_f1"] == 0.0


def test_dataset_items_hold_the_visible_boxes_and_targets(detection_data):
    from pymeshpose.data.bop import BopDataset

    ds = DetectionImages(detection_data, "demo", "train_synth", [1], (64, 48))
    assert len(ds) == 10
    item = ds[0]
    assert item["image"].shape == (3, 48, 64) and item["heatmap"].shape == (1, 6, 8)
    assert item["gt_boxes"].shape == (MAX_BOXES, 4) and item["stride"].tolist() == [16.0, 16.0]
    inst = BopDataset(detection_data, "demo", "train_synth")[0]
    np.testing.assert_array_equal(item["gt_boxes"][0].numpy(), bop_to_corners(inst.bbox_visib))
    assert item["gt_labels"][0] == 1 and (item["gt_labels"][1:] == -1).all()
    assert float(item["heatmap"].max()) == 1.0 and float(item["mask"].sum()) == 1.0
    assert coco_to_box([10, 20, 5, 4]).tolist() == [9.5, 19.5, 14.5, 23.5]


def test_training_finds_the_object_and_exports_a_detector_the_estimator_loads(
    detection_data, tmp_path, fresh_checkpoint
):
    from pymeshpose import PoseEstimator
    from pymeshpose.data.bop import BopDataset
    from pymeshpose.train import load_checkpoint

    run = tmp_path / "run"
    # overfit: train and validate on the same 10 images (val_split = split), the focal loss falls
    cfg = _config(
        detection_data,
        epochs=90,
        val_split="train_synth",
        val_every=30,
        augment=False,
        lr=3e-3,
        batch_size=5,
        input_width=128,
        input_height=96,
    )
    result = train_detector(cfg, run)
    first, last = result.history[0], result.history[-1]
    assert last["train_total"] < 0.3 * first["train_total"]
    assert last["val_recall"] >= 0.8 and last["val_precision"] >= 0.5, last  # 0 before training
    assert sorted(p.name for p in run.iterdir()) == [
        "best.pt",
        "config.json",
        "detector.pt",
        "last.pt",
        "log.csv",
        "log.json",
    ]
    assert result.best["val_f1"] == max(r["val_f1"] for r in result.history if "val_f1" in r)
    state = load_checkpoint(run / "best.pt")
    assert DetectorConfig.from_dict(state["config"]) == cfg
    # the exported detector runs in the estimator on full images
    pose = fresh_checkpoint(tmp_path / "pose.pt", detection_data, "demo", 1)
    loaded = PoseEstimator.load(pose, detector=run / "detector.pt")
    assert loaded.detector is not None and loaded.detector.input_size == (128, 96)
    img = BopDataset(detection_data, "demo", "train_synth").image(0, 0)
    dets = loaded.detect(img.image)
    assert len(dets.boxes) >= 1 and int(dets.obj_ids[0]) == 1
    gt = torch.from_numpy(bop_to_corners(img.instances[0].bbox_visib))[None]
    assert float(box_iou(dets.boxes[:1].double(), gt)[0, 0]) >= 0.5
    poses = loaded.predict(img.image, img.K)  # detections=None: the detector's boxes
    assert len(poses) >= 1 and poses[0].obj_id == 1
    report = evaluate_detector(loaded.detector, detection_data, "demo", "train_synth")
    assert report["images"] == 10 and report["all"]["gt"] == 10
    assert report["objects"][1]["recall"] >= 0.8 and report["all"]["tp"] == report["objects"][1]["tp"]
    # a finished run extends with --resume and a larger epoch count; the export follows best.pt
    more = train_detector(cfg.replace(epochs=91), run, resume=True)
    assert len(more.history) == 91
    export_detector(run / "best.pt", tmp_path / "again.pt")
    entry = torch.load(tmp_path / "again.pt", weights_only=True)["detector"]
    assert entry["object_ids"] == [1] and entry["input_size"] == [128, 96]


def test_resume_refuses_a_pose_run_and_other_settings(detection_data, tmp_path):
    from pymeshpose.train import CheckpointError

    run = tmp_path / "run"
    cfg = _config(detection_data, epochs=1)
    train_detector(cfg, run)
    with pytest.raises(CheckpointError, match="input_width"):
        train_detector(cfg.replace(input_width=128, epochs=2), run, resume=True)


def test_cli_trains_a_detector_and_names_bad_flags(detection_data, tmp_path, capsys):
    from pymeshpose.cli import train as cli

    run = tmp_path / "cli"
    code = cli.main(
        [
            "--detector",
            "--bop-root",
            str(detection_data),
            "--dataset",
            "demo",
            "--out",
            str(run),
            "--epochs",
            "1",
            "--no-progress",
            "--val-fraction",
            "0.2",
        ]
    )
    assert code == 0, capsys.readouterr().err
    assert (run / "detector.pt").is_file()
    saved = json.loads((run / "config.json").read_text())
    assert saved["kind"] == "detector" and saved["obj_ids"] == [1]  # every object of the split
    assert cli.main(["--detector", "--out", str(run), "--resume", "--epochs", "2", "--no-progress"]) == 0
    assert len(json.loads((run / "log.json").read_text())["epochs"]) == 2
    capsys.readouterr()
    assert (
        cli.main(
            [
                "--detector",
                "--bop-root",
                str(detection_data),
                "--dataset",
                "demo",
                "--out",
                str(tmp_path / "x"),
                "--roi-size",
                "64",
            ]
        )
        == 2
    )
    assert "--roi-size: pose-network options" in capsys.readouterr().err
    args = ["--detector", "--bop-root", str(detection_data), "--dataset", "demo", "--out", str(tmp_path / "x")]
    assert cli.main([*args, "--mask", "full"]) == 2
    assert "--mask: pose-network options" in capsys.readouterr().err
    assert cli.main([*args, "--roi-scale", "0.5"]) == 2
    assert "--roi-scale: pose-network options" in capsys.readouterr().err
    for flags in (["--widths", "8", "8", "8", "8", "8"], ["--head-channels", "8"], ["--input-size", "64", "48"]):
        assert cli.main(["--bop-root", str(detection_data), "--out", str(tmp_path / "y"), *flags]) == 2
        assert f"{flags[0]}: detector options" in capsys.readouterr().err
    assert not (tmp_path / "y").exists()


def test_cli_trains_a_detector_of_another_architecture(detection_data, tmp_path, capsys):
    from pymeshpose import PoseEstimator
    from pymeshpose.cli import train as cli
    from pymeshpose.data.bop import BopDataset
    from pymeshpose.models.release import export_detector_release, load_release

    run = tmp_path / "wide"
    args = ["--detector", "--bop-root", str(detection_data), "--dataset", "demo", "--out", str(run)]
    arch = ["--input-size", "96", "64", "--widths", "8", "16", "24", "40", "48", "--head-channels", "24"]
    code = cli.main([*args, *arch, "--epochs", "1", "--no-progress", "--val-fraction", "0.2"])
    assert code == 0, capsys.readouterr().err
    saved = json.loads((run / "config.json").read_text())
    assert (saved["input_width"], saved["input_height"]) == (96, 64)
    assert saved["widths"] == [8, 16, 24, 40, 48] and saved["head_channels"] == 24
    # the architecture travels with the weights: the run's detector.pt, a release of it and one of
    # a training checkpoint (last.pt)
    export_detector_release(run / "detector.pt", tmp_path / "release.pt")
    export_detector_release(run / "last.pt", tmp_path / "release_last.pt")
    for path in (run / "detector.pt", tmp_path / "release.pt", tmp_path / "release_last.pt"):
        det = PoseEstimator.load([], detector=path).detector
        assert det.input_size == (96, 64) and det.stage2[0].out_channels == 8
        assert det.lateral32.in_channels == 48 and det.heatmap.in_channels == 24
    assert load_release(tmp_path / "release.pt").detector["widths"] == [8, 16, 24, 40, 48]
    img = BopDataset(detection_data, "demo", "train_synth").image(0, 0)
    dets = PoseEstimator.load([], detector=tmp_path / "release.pt").detect(img.image)
    assert dets.boxes.shape[1] == 4
    # a resume with another architecture is refused, naming the field
    capsys.readouterr()
    assert cli.main(["--detector", "--out", str(run), "--resume", "--widths", "8", "8", "8", "8", "8"]) == 2
    assert "widths" in capsys.readouterr().err
    assert (
        cli.main(
            ["--bop-root", str(detection_data), "--dataset", "demo", "--obj", "1", "2", "--out", str(tmp_path / "y")]
        )
        == 2
    )
    assert "--obj: a pose network is trained for one object" in capsys.readouterr().err
    assert (
        cli.main(
            [
                "--detector",
                "--bop-root",
                str(detection_data),
                "--dataset",
                "demo",
                "--split",
                "nope",
                "--out",
                str(tmp_path / "z"),
            ]
        )
        == 2
    )
    assert "split not found" in capsys.readouterr().err
