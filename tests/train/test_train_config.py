import json

import pytest

from pymeshpose.train import TrainConfig, load_config, save_config
from pymeshpose.train.config import RUNTIME_FIELDS


def test_defaults_are_the_recipe_that_trains_on_synthetic_images():
    c = TrainConfig()
    assert (c.lr, c.batch_size, c.epochs, c.lr_step, c.lr_gamma) == (3e-4, 8, 75, 25, 0.3)
    assert (c.lambda_r, c.teacher_forcing, c.pose_warmup) == (1.0, 10.0, 2.0)
    assert (c.lambda_s, c.lambda_g, c.lambda_p, c.lambda_m) == (1.0, 1.0, 0.5, 1000.0)
    assert (c.lambda_v, c.lambda_e, c.lambda_l) == (1.0, 1.0, 1.0)
    assert c.augment and c.augment_recipe == "strong"
    assert c.mask == "visib"
    assert (c.roi_shift, c.roi_scale) == (0.1, 0.25)


def test_a_saved_config_from_before_the_recipe_choice_reads_as_basic():
    d = TrainConfig().to_dict()
    del d["augment_recipe"]
    assert TrainConfig.from_dict(d).augment_recipe == "basic"
    assert TrainConfig.from_dict({**d, "augment_recipe": "strong"}).augment_recipe == "strong"


def test_a_saved_config_from_before_the_head_and_teacher_forcing_reads_without_them():
    d = TrainConfig().to_dict()
    del d["lambda_r"], d["teacher_forcing"]
    old = TrainConfig.from_dict(d)
    assert (old.lambda_r, old.teacher_forcing) == (0.0, 0.0)
    assert TrainConfig.from_dict({**d, "lambda_r": 0.5}).lambda_r == 0.5


def test_unknown_augment_recipe_is_refused():
    with pytest.raises(ValueError, match="augment_recipe: expected one of basic, strong, got 'heavy'"):
        TrainConfig(augment_recipe="heavy")


def test_frozen():
    with pytest.raises(Exception, match="cannot assign"):
        TrainConfig().lr = 0.1


def test_dict_round_trip_is_plain_json():
    c = TrainConfig(obj_id=5, mesh_vertices=200, val_split="test", lr=3e-4)
    d = c.to_dict()
    assert json.loads(json.dumps(d)) == d
    assert TrainConfig.from_dict(json.loads(json.dumps(d))) == c


def test_file_round_trip(tmp_path):
    c = TrainConfig(epochs=3, seed=11)
    save_config(c, tmp_path / "config.json")
    assert load_config(tmp_path / "config.json") == c
    assert not list(tmp_path.glob("*.tmp"))


def test_int_accepted_for_float():
    assert TrainConfig(lr=1).lr == 1.0 and isinstance(TrainConfig(lr=1).lr, float)


@pytest.mark.parametrize(
    "changes, error, match",
    [
        ({"lr": 0.0}, ValueError, "lr: expected a value > 0, got 0.0"),
        ({"batch_size": 0}, ValueError, "batch_size: expected a value > 0"),
        ({"batch_size": 2.5}, TypeError, "batch_size: expected int, got float"),
        ({"epochs": True}, TypeError, "epochs: expected int, got bool"),
        ({"val_fraction": 1.0}, ValueError, r"val_fraction: expected a value in \[0, 1\)"),
        ({"device": "tpu"}, ValueError, "device: expected 'cpu' or 'cuda', got 'tpu'"),
        ({"mesh_vertices": 2}, ValueError, "mesh_vertices, mesh_factor: expected >= 4 and >= 2, got 2, 4"),
        ({"mesh_vertices": 40, "mesh_levels": 3}, ValueError, "mesh_levels: the coarsest of 3 levels would have"),
        ({"lr": float("nan")}, ValueError, "lr: expected a finite number"),
        ({"dataset": 3}, TypeError, "dataset: expected str, got int"),
        ({"lambda_p": -1.0}, ValueError, "lambda_p: expected a value >= 0"),
        ({"roi_shift": -0.1}, ValueError, "roi_shift: expected a value >= 0, got -0.1"),
        ({"roi_scale": float("inf")}, ValueError, "roi_scale: expected a finite number, got inf"),
        ({"roi_pad": float("inf")}, ValueError, "roi_pad: expected a finite number, got inf"),
    ],
)
def test_bad_values_raise(changes, error, match):
    with pytest.raises(error, match=match):
        TrainConfig(**changes)


def test_unknown_field_raises():
    with pytest.raises(ValueError, match="unknown field.*bogus"):
        TrainConfig.from_dict({"bogus": 1})


def test_load_bad_file(tmp_path):
    (tmp_path / "c.json").write_text("[1, 2")
    with pytest.raises(ValueError, match="c.json: not a readable config file"):
        load_config(tmp_path / "c.json")


def test_training_differences_ignore_runtime_fields():
    a = TrainConfig()
    b = a.replace(epochs=40, device="cuda", workers=4, bop_root="/elsewhere", progress=False, checkpoint_every=9)
    assert a.training_differences(b) == []
    assert a.training_differences(a.replace(lr=0.1, seed=3)) == ["lr", "seed"]
    assert {"epochs", "device", "workers", "bop_root"} <= RUNTIME_FIELDS
