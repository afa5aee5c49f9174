import json
import re
import shutil

import pytest
import torch

from pymeshpose.cli import eval as eval_cli
from pymeshpose.cli import export, predict
from pymeshpose.cli import main as cli_main
from pymeshpose.models import release


@pytest.fixture(scope="module")
def detector_file(tmp_path_factory):
    from pymeshpose.models.detector import CenterNetDetector

    torch.manual_seed(0)
    det = CenterNetDetector([1], input_size=(64, 48))
    path = tmp_path_factory.mktemp("det") / "detector.pt"
    torch.save({"detector": {"object_ids": [1], "input_size": [64, 48], "state_dict": det.state_dict()}}, path)
    return path


def test_help_and_dispatch(capfd):
    assert export.main(["--help"]) == 0
    out = capfd.readouterr().out
    assert "--checkpoint" in out and "--detector" in out and "--full-precision" in out and "--no-mesh" in out
    assert cli_main.main(["--help"]) == 0
    assert "export" in capfd.readouterr().out
    assert cli_main.main(["export", "--help"]) == 0


def test_export_a_pose_network(tiny_dataset, tiny_checkpoint, tmp_path, capfd):
    out = tmp_path / "obj_000001.pt"
    assert export.main(["--checkpoint", str(tiny_checkpoint), "--out", str(out)]) == 0
    printed = capfd.readouterr().out
    assert re.search(rf"wrote {re.escape(str(out))}: \d+\.\d\d MB \(float16 weights", printed), printed
    loaded = release.load_release(out)
    assert loaded.obj_id == 1 and loaded.precision == "float16"
    full = tmp_path / "full.pt"
    assert (
        export.main(
            [
                "--checkpoint",
                str(tiny_checkpoint),
                "--out",
                str(full),
                "--full-precision",
                "--models-dir",
                str(tiny_dataset / "demo" / "models"),
            ]
        )
        == 0
    )
    assert "float32 weights" in capfd.readouterr().out
    assert release.load_release(full).precision == "float32"
    assert out.stat().st_size < full.stat().st_size


def test_export_without_the_mesh(tiny_dataset, tiny_checkpoint, tmp_path, capfd):
    from pymeshpose.data.objects import ObjectModel

    out = tmp_path / "obj_000001.pt"
    assert export.main(["--checkpoint", str(tiny_checkpoint), "--out", str(out), "--no-mesh"]) == 0
    printed = capfd.readouterr().out
    assert re.search(r"MB \(float16 weights, no copy of the object's mesh;", printed), printed
    entry = torch.load(out, weights_only=True)["object"]
    assert entry["mesh_included"] is False and not {"vertices", "faces", "colors"} & set(entry)
    loaded = release.load_release(out)
    model = ObjectModel.from_bop(tiny_dataset / "demo" / "models", 1)
    assert not loaded.mesh_included and loaded.mesh_hash == model.content_hash()
    assert loaded.object.num_vertices == loaded.hierarchy.num_vertices[0] < model.num_vertices


def test_export_a_detector(detector_file, tmp_path, capfd):
    out = tmp_path / "detector.pt"
    assert export.main(["--detector", str(detector_file), "--out", str(out)]) == 0
    assert "MB" in capfd.readouterr().out
    assert isinstance(release.load_release(out), release.DetectorRelease)


@pytest.mark.parametrize(
    "args, match",
    [
        (["--checkpoint", "nope.pt", "--out", "x.pt"], "nope.pt: no such checkpoint file"),
        (["--detector", "nope.pt", "--out", "x.pt"], "nope.pt: no such checkpoint file"),
        (["--detector", "d.pt", "--models-dir", "m", "--out", "x.pt"], "--models-dir: only with --checkpoint"),
        (["--detector", "d.pt", "--no-mesh", "--out", "x.pt"], "--no-mesh: only with --checkpoint"),
        (["--out", "x.pt"], "one of the arguments --checkpoint --detector is required"),
        (["--checkpoint", "a.pt", "--detector", "b.pt", "--out", "x.pt"], "not allowed with argument"),
        (["--checkpoint", "a.pt"], "required: --out"),
    ],
)
def test_errors_exit_2_with_one_line(tmp_path, monkeypatch, capfd, args, match):
    monkeypatch.chdir(tmp_path)
    assert export.main(args) == 2
    err = capfd.readouterr().err
    assert match in err, err
    assert "Traceback" not in err
    if "usage" not in err:
        assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.pt").exists()


def test_a_models_folder_without_the_object(tiny_checkpoint, tmp_path, capfd):
    assert (
        export.main(
            ["--checkpoint", str(tiny_checkpoint), "--out", str(tmp_path / "x.pt"), "--models-dir", str(tmp_path)]
        )
        == 2
    )
    assert "obj_000001.ply" in capfd.readouterr().err


@pytest.fixture()
def shipped(tiny_checkpoint, detector_file, tmp_path, monkeypatch):
    """A shipped set "lmo" of the tiny checkpoint's release and a detector, in a temporary weights folder."""
    root = tmp_path / "weights"
    release.export_pose_release(tiny_checkpoint, root / "lmo" / "obj_000001.pt")
    release.export_detector_release(detector_file, root / "lmo" / "detector.pt")
    (root / "detector_only").mkdir()
    shutil.copy(root / "lmo" / "detector.pt", root / "detector_only" / "detector.pt")
    monkeypatch.setattr(release, "WEIGHTS_ROOT", root)
    return root


def test_predict_and_eval_take_a_shipped_set(tiny_dataset, shipped, tmp_path, capfd):
    from pymeshpose.data.bop import BopDataset

    inst = BopDataset(tiny_dataset, "demo", "test_synth")[0]
    x, y, w, h = inst.bbox_visib
    camera = str(tiny_dataset / "demo" / "camera.json")
    box = ["--box", "1", str(x - 0.5), str(y - 0.5), str(x + w + 0.5), str(y + h + 0.5)]
    rc = predict.main(["--checkpoint", "lmo", "--image", str(inst.rgb_path), "--camera", camera, *box])
    captured = capfd.readouterr()
    assert rc == 0, captured.err
    poses = json.loads(captured.out)
    assert len(poses) == 1 and poses[0]["obj_id"] == 1
    # no box: the set's detector runs (fresh weights: any number of detections)
    assert predict.main(["--checkpoint", "lmo", "--image", str(inst.rgb_path), "--camera", camera]) == 0
    capfd.readouterr()
    rc = predict.main(["--checkpoint", "detector_only", "--image", str(inst.rgb_path), "--camera", camera, *box])
    assert rc == 2 and "no pose network" in capfd.readouterr().err
    rc = predict.main(["--checkpoint", "lmo3", "--image", str(inst.rgb_path), "--camera", camera, *box])
    err = capfd.readouterr().err
    assert rc == 2 and "shipped sets: detector_only, lmo" in err and len(err.strip().splitlines()) == 1

    out = tmp_path / "ev"
    rc = eval_cli.main(
        [
            "--checkpoint",
            "lmo",
            "--bop-root",
            str(tiny_dataset),
            "--dataset",
            "demo",
            "--split",
            "test_synth",
            "--out",
            str(out),
            "--no-progress",
            "--pictures",
            "0",
        ]
    )
    assert rc == 0, capfd.readouterr().err
    assert json.loads((out / "results.json").read_text())["per_object"]["1"]["count"] == 4
