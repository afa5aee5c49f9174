import pytest

from pymeshpose.cli import main as cli
from pymeshpose.cli.synth import main
from pymeshpose.data.bop import BopDataset, load_json


def test_render_mode_writes_a_bop_split(shared_data, tmp_path, capsys):
    args = [
        "--bop-root",
        str(shared_data),
        "--dataset",
        "lmo",
        "--obj",
        "1",
        "--out",
        str(tmp_path),
        "--backgrounds",
        str(shared_data / "backgrounds"),
        "--seed",
        "3",
        "--workers",
        "1",
        "--occluders",
        "0",
        "0",
        "--shapes",
        "1",
        "1",
        "--distance",
        "500",
        "700",
        "--no-progress",
    ]
    assert cli.main(["synth", *args, "--num-images", "2"]) == 0
    assert "--bop-root" in capsys.readouterr().out
    ds = BopDataset(tmp_path, "lmo", "train_synth")
    assert len(ds) == 2 and all(500 <= (inst.t @ inst.t) ** 0.5 <= 700 for inst in ds)
    config = load_json(tmp_path / "lmo" / "train_synth" / "synth_config.json")
    assert config["seed"] == 3 and config["occlusion"]["shapes"] == [1, 1] and config["backgrounds"]
    assert main(args + ["--num-images", "4"]) == 0  # resume to 4 images
    assert len(BopDataset(tmp_path, "lmo", "train_synth").image_keys) == 4


def test_linemod_split_needs_one_object_and_a_source(shared_data, tmp_path, capsys):
    base = ["--bop-root", str(shared_data), "--dataset", "lmo", "--out", str(tmp_path), "--num-images", "1"]
    assert main(base + ["--obj", "1", "--obj", "5", "--linemod-split", "--source-split", "test"]) == 2
    assert "--linemod-split: needs --source-split and exactly one --obj" in capsys.readouterr().err
    # LM-O's test images have no masks: the paste mode reports it
    assert main(base + ["--obj", "1", "--mode", "paste", "--source-split", "test", "--linemod-split"]) == 2
    assert "mask_visib" in capsys.readouterr().err
    split = load_json(tmp_path / "lmo" / "train_synth" / "linemod_split.json")
    assert len(split["train"]) + len(split["test"]) == len(BopDataset(shared_data, "lmo", "test", obj_ids=[1]))


def test_bad_arguments(shared_data, tmp_path, capsys):
    base = ["--bop-root", str(shared_data), "--dataset", "lmo", "--out", str(tmp_path), "--num-images", "1"]
    assert main(base + ["--obj", "4"]) == 2
    assert "obj_ids: expected objects of lmo" in capsys.readouterr().err
    assert main(base + ["--obj", "1", "--distance", "0", "10"]) == 2
    assert "distance" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(base)  # no --obj
    assert e.value.code == 2


def test_several_objects_after_one_obj_flag(shared_data, tmp_path):
    args = [
        "--bop-root",
        str(shared_data),
        "--dataset",
        "lmo",
        "--obj",
        "1",
        "5",
        "--obj",
        "6",
        "--out",
        str(tmp_path),
        "--workers",
        "1",
        "--num-images",
        "1",
        "--occluders",
        "0",
        "0",
        "--no-progress",
    ]
    assert main(args) == 0
    assert load_json(tmp_path / "lmo" / "train_synth" / "synth_config.json")["obj_ids"] == [1, 5, 6]
    assert sorted(inst.obj_id for inst in BopDataset(tmp_path, "lmo", "train_synth")) == [1, 5, 6]


def test_distractors_flags(shared_data, tmp_path, capsys):
    base = [
        "--bop-root",
        str(shared_data),
        "--dataset",
        "lmo",
        "--obj",
        "1",
        "--out",
        str(tmp_path),
        "--workers",
        "1",
        "--no-progress",
        "--num-images",
        "1",
    ]
    assert main(base + ["--occluders", "0", "0", "--distractors", "2", "3", "--distractor-size", "50", "60"]) == 0
    config = load_json(tmp_path / "lmo" / "train_synth" / "synth_config.json")
    assert config["distractors"]["count"] == [2, 3] and config["distractors"]["diameter"] == [50.0, 60.0]
    assert len(BopDataset(tmp_path, "lmo", "train_synth")) == 1  # the distractors are not annotated
    assert main(base + ["--out", str(tmp_path / "b"), "--distractors", "3", "2"]) == 2
    assert "count: expected 0 <= low <= high" in capsys.readouterr().err
