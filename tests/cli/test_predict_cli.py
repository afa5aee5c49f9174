import json

import numpy as np
import pytest

from pymeshpose.cli import predict
from pymeshpose.data.bop import save_camera, save_image


@pytest.fixture()
def files(tmp_path):
    image = tmp_path / "im.png"
    save_image(image, np.zeros((24, 32, 3), np.uint8))
    camera = tmp_path / "camera.json"
    save_camera(camera, {"K": np.array([[30.0, 0, 16], [0, 30, 12], [0, 0, 1]]), "width": 32, "height": 24})
    return image, camera


def test_help(capfd):
    assert predict.main(["--help"]) == 0
    assert "--checkpoint" in capfd.readouterr().out


@pytest.mark.parametrize(
    "which, match",
    [
        ("image", "--image: .*nope.png: no such file"),
        ("camera", "--camera: .*nope.json: no such file"),
        ("checkpoint", "nope.pt: no such checkpoint file"),
    ],
)
def test_bad_files_exit_2_with_one_line(files, tmp_path, capfd, which, match):
    import re

    image, camera = files
    args = {"image": str(image), "camera": str(camera), "checkpoint": str(tmp_path / "nope.pt")}
    args[which] = str(tmp_path / {"image": "nope.png", "camera": "nope.json", "checkpoint": "nope.pt"}[which])
    rc = predict.main(
        [
            "--checkpoint",
            args["checkpoint"],
            "--image",
            args["image"],
            "--camera",
            args["camera"],
            "--box",
            "1",
            "0",
            "0",
            "10",
            "10",
        ]
    )
    err = capfd.readouterr().err
    assert rc == 2
    assert re.search(match, err), err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_camera_with_cam_K(tmp_path):
    path = tmp_path / "cam.json"
    path.write_text(json.dumps({"cam_K": [1, 0, 2, 0, 3, 4, 0, 0, 1]}))
    np.testing.assert_array_equal(predict.read_camera(path), [[1, 0, 2], [0, 3, 4], [0, 0, 1]])
    path.write_text(json.dumps({"cam_K": [1, 0, 2]}))
    with pytest.raises(ValueError, match="9 numbers"):
        predict.read_camera(path)


def test_missing_required_argument_exits_2(capfd):
    assert predict.main(["--image", "x.png"]) == 2
    assert "required" in capfd.readouterr().err


def _boxed(tiny_dataset, tiny_checkpoint):
    """predict's arguments for the first test image of the tiny dataset, with its visible box."""
    from pymeshpose.data.bop import BopDataset

    inst = BopDataset(tiny_dataset, "demo", "test_synth")[0]
    x, y, w, h = inst.bbox_visib
    box = [str(v) for v in (x - 0.5, y - 0.5, x + w + 0.5, y + h + 0.5)]
    camera = str(tiny_dataset / "demo" / "camera.json")
    return ["--checkpoint", str(tiny_checkpoint), "--image", str(inst.rgb_path), "--camera", camera, "--box", "1", *box]


def test_predict_prints_poses(tiny_dataset, tiny_checkpoint, tmp_path, capfd):
    from pymeshpose.data.bop import BopDataset

    inst = BopDataset(tiny_dataset, "demo", "test_synth")[0]
    out_image = tmp_path / "drawn.png"
    rc = predict.main([*_boxed(tiny_dataset, tiny_checkpoint), "--out-image", str(out_image)])
    captured = capfd.readouterr()
    assert rc == 0, captured.err
    poses = json.loads(captured.out)
    assert len(poses) == 1 and poses[0]["obj_id"] == 1
    R = np.array(poses[0]["R"]).reshape(3, 3)
    assert abs(np.linalg.det(R) - 1) < 1e-9 and len(poses[0]["t"]) == 3 and 0 < poses[0]["score"] <= 1
    assert out_image.is_file()
    assert (
        predict.main(
            [
                "--checkpoint",
                str(tiny_checkpoint),
                "--image",
                str(inst.rgb_path),
                "--camera",
                str(tiny_dataset / "demo" / "camera.json"),
            ]
        )
        == 2
    )
    assert "no detections" in capfd.readouterr().err


def test_search_flags_reach_the_estimator(tiny_dataset, tiny_checkpoint, capfd):
    base = _boxed(tiny_dataset, tiny_checkpoint)
    assert predict.main([*base, "--score", "reconstruction"]) == 0
    paper = json.loads(capfd.readouterr().out)[0]
    assert paper["score"] == pytest.approx(paper["reconstruction_score"] * paper["detection_score"])
    assert predict.main([*base, "--roi-scales", "0.9", "1", "1.2", "--roi-shift", "0.1"]) == 0
    framed = json.loads(capfd.readouterr().out)
    assert len(framed) == 1 and framed[0]["score"] == framed[0]["silhouette_iou"]
    assert framed[0]["score"] >= paper["silhouette_iou"]  # the plain box is one of the framings
    assert predict.main([*base, "--roi-shift", "1.5"]) == 2
    err = capfd.readouterr().err
    assert "--roi-shift: expected a fraction of the box side in [0, 1), got 1.5" in err
    assert "Traceback" not in err
