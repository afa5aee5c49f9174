"""Bad files: each gets an error that names the file and says what is wrong.

What the readers' own unit tests already cover (tests/data/test_bop.py: malformed scene_gt entries,
invalid JSON in scene_camera.json, missing files, garbage PNG; tests/data/test_objects.py: NaN
vertices, point clouds, garbage PLY; tests/train/test_checkpoint.py: truncated, pickled, other
version/object checkpoints through load_checkpoint) is not repeated. Added here: empty and
truncated JSON of the other BOP files, NaN intrinsics, truncated images, images whose mask has
another size, empty/truncated/non-triangular/degenerate mesh files, and bad checkpoints reaching
the consumers (PoseEstimator.load and the train/predict commands).
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import torch
import trimesh

from pymeshpose import PoseEstimator
from pymeshpose.cli import predict as predict_cli
from pymeshpose.cli import train as train_cli
from pymeshpose.data import BopDataset, BopWriter, ObjectModel
from pymeshpose.data.bop import gt_info_from_masks, save_models_info
from pymeshpose.data.crops import RoiDataset
from pymeshpose.render import RenderObject, render_masks
from pymeshpose.train import FORMAT_VERSION, CheckpointError

H, W = 48, 64
K = np.array([[80.0, 0, 32], [0, 80, 24], [0, 0, 1]])


@pytest.fixture
def toy(tmp_path):
    """A small BOP dataset: ``root/toy/{models, train/000000}``, two 64 x 48 images of one icosphere."""
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=20.0)
    models = tmp_path / "toy" / "models"
    models.mkdir(parents=True)
    sphere.export(models / "obj_000001.ply")
    model = ObjectModel(sphere.vertices, sphere.faces, obj_id=1)
    save_models_info(models / "models_info.json", {1: model.model_info()})
    rng = np.random.default_rng(0)
    with BopWriter(tmp_path, "toy", "train", image_ext=".png") as w:
        for im_id in range(2):
            t = np.array([rng.uniform(-20, 20), rng.uniform(-10, 10), 300.0])
            obj = RenderObject(sphere.vertices, np.asarray(sphere.faces, np.int64), np.eye(3), t)
            m = render_masks([obj], K, H, W)
            image = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
            w.add_image(
                0,
                im_id,
                image,
                K,
                [{"obj_id": 1, "cam_R_m2c": np.eye(3), "cam_t_m2c": t}],
                gt_info=[gt_info_from_masks(m.full[0], m.visible[0])],
                masks=[m.full[0]],
                masks_visib=[m.visible[0]],
            )
    return tmp_path


def scene(root):
    return root / "toy" / "train" / "000000"


# ---------------------------------------------------------------- BOP JSON


@pytest.mark.parametrize("name", ["scene_gt.json", "scene_camera.json", "scene_gt_info.json"])
@pytest.mark.parametrize("damage", ["empty", "truncated"])
def test_empty_or_truncated_scene_json_names_the_file(toy, name, damage):
    path = scene(toy) / name
    text = path.read_text()
    path.write_text("" if damage == "empty" else text[: len(text) // 2])
    with pytest.raises(ValueError, match=rf"{re.escape(str(path))}: invalid JSON"):
        BopDataset(toy, "toy", "train")


def test_scene_camera_of_the_wrong_kind_names_the_file(toy):
    path = scene(toy) / "scene_camera.json"
    path.write_text("[1, 2, 3]")
    with pytest.raises(ValueError, match=r"scene_camera.json: expected a JSON object keyed by image id, got list"):
        BopDataset(toy, "toy", "train")


def test_nan_intrinsics_name_the_file_and_the_image(toy):
    path = scene(toy) / "scene_camera.json"
    content = json.loads(path.read_text())
    content["1"]["cam_K"][0] = float("nan")  # json writes NaN, which Python's json reads back
    path.write_text(json.dumps(content))
    with pytest.raises(
        ValueError, match=r"scene_camera.json: image 1: 'cam_K' expected numbers, got nan at position 0"
    ):
        BopDataset(toy, "toy", "train")


def test_truncated_models_info_names_the_file(toy):
    path = toy / "toy" / "models" / "models_info.json"
    path.write_text(path.read_text()[:20])
    with pytest.raises(ValueError, match=r"models_info.json: invalid JSON"):
        BopDataset(toy, "toy", "train")


# ---------------------------------------------------------------- images


@pytest.mark.parametrize("ext", [".png", ".jpg"])
def test_truncated_image_names_the_file(toy, ext):
    from pymeshpose.data.bop import save_image

    path = scene(toy) / "rgb" / f"000000{ext}"
    (scene(toy) / "rgb" / "000000.png").unlink()
    save_image(path, np.random.default_rng(0).integers(0, 256, (H, W, 3), dtype=np.uint8))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=rf"{re.escape(str(path))}: cannot decode the image"):
        _ = BopDataset(toy, "toy", "train")[0].image


def test_empty_image_file_names_it(toy):
    path = scene(toy) / "rgb" / "000001.png"
    path.write_bytes(b"")
    with pytest.raises(ValueError, match=rf"{re.escape(str(path))}: cannot decode"):
        _ = BopDataset(toy, "toy", "train")[1].image


def test_a_mask_of_another_size_than_its_image_names_both_files(toy, tmp_path):
    # A crop would silently cut the mask at other pixels than the image: a wrong training target.
    from pymeshpose.data.bop import save_mask

    mask = scene(toy) / "mask_visib" / "000001_000000.png"
    save_mask(mask, np.ones((H // 2, W // 2), bool))
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=20.0)
    model = ObjectModel(sphere.vertices, sphere.faces, obj_id=1)
    hierarchy = model.mesh_hierarchy(num_vertices=40, num_levels=2, cache_dir=tmp_path / "cache")
    ds = RoiDataset(toy, "toy", "train", 1, size=32, scales=1, model=model, hierarchy=hierarchy, augment=None)
    assert ds[0]["image"].shape == (3, 32, 32)
    with pytest.raises(ValueError, match=rf"{re.escape(str(mask))}: mask of 32 x 24 pixels, .*000001.png is 64 x 48"):
        ds[1]


# ---------------------------------------------------------------- meshes


def test_empty_and_truncated_mesh_files_name_the_file(tmp_path):
    empty = tmp_path / "empty.ply"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match=r"empty.ply: cannot read the mesh"):
        ObjectModel.from_file(empty)
    box = tmp_path / "box.ply"
    trimesh.creation.box(extents=(10, 20, 30)).export(box)
    data = box.read_bytes()
    box.write_bytes(data[:-40])
    with pytest.raises(ValueError, match=r"box.ply: cannot read the mesh"):
        ObjectModel.from_file(box)


def test_polygon_faces_are_triangulated(tmp_path):
    # a square pyramid: one quad and four triangles -> 2 + 4 triangles; a pentagon fan gives 3
    path = tmp_path / "pyramid.obj"
    path.write_text("v 0 0 0\nv 10 0 0\nv 10 10 0\nv 0 10 0\nv 5 5 10\nf 1 2 3 4\nf 1 2 5\nf 2 3 5\nf 3 4 5\nf 4 1 5\n")
    model = ObjectModel.from_file(path)
    assert model.num_faces == 6 and model.num_vertices == 5
    area = trimesh.Trimesh(model.vertices, model.faces).area
    assert area == pytest.approx(100 + 4 * 0.5 * 10 * np.hypot(10, 5))


def test_a_mesh_file_without_a_usable_triangle_names_the_file(tmp_path):
    degenerate = tmp_path / "line.obj"
    degenerate.write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")
    with pytest.raises(ValueError, match=r"line.obj: every face is degenerate"):
        ObjectModel.from_file(degenerate)
    lines = tmp_path / "polyline.obj"
    lines.write_text("v 0 0 0\nv 1 0 0\nv 2 1 0\nl 1 2 3\n")
    with pytest.raises(ValueError, match=r"polyline.obj: the mesh has no faces"):
        ObjectModel.from_file(lines)
    out_of_range = tmp_path / "index.obj"
    out_of_range.write_text("v 0 0 0\nv 1 0 0\nv 2 1 0\nf 1 2 9\n")
    with pytest.raises(ValueError, match=r"index.obj: cannot read the mesh"):
        ObjectModel.from_file(out_of_range)


# ---------------------------------------------------------------- checkpoints at their consumers


class _Payload:
    """Unpickling this creates a file: a stand-in for arbitrary code carried by a checkpoint."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (type(self.marker).touch, (self.marker,))


def test_estimator_load_refuses_bad_checkpoints_naming_them(tiny_run, tmp_path):
    good = tiny_run.run / "last.pt"
    state = torch.load(good, weights_only=True)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[:5000])
    with pytest.raises(CheckpointError, match=r"truncated.pt: truncated or corrupt checkpoint"):
        PoseEstimator.load(truncated, models_dir=tiny_run.models)
    newer = tmp_path / "newer.pt"
    torch.save({**state, "format_version": FORMAT_VERSION + 1}, newer)
    with pytest.raises(CheckpointError, match=rf"newer.pt: checkpoint format version {FORMAT_VERSION + 1}"):
        PoseEstimator.load(newer, models_dir=tiny_run.models)
    marker = tmp_path / "executed"
    evil = tmp_path / "evil.pt"
    torch.save({**state, "model": _Payload(marker)}, evil)
    with pytest.raises(CheckpointError, match=r"evil.pt: refused, the file holds pickled objects"):
        PoseEstimator.load(evil, models_dir=tiny_run.models)
    assert not marker.exists(), "the pickled payload was executed"


def test_estimator_load_refuses_a_checkpoint_of_another_object(tiny_run):
    # the same id, another mesh: the network's graph would not match the model's hierarchy
    box = trimesh.creation.box(extents=(30, 40, 50)).subdivide().subdivide()
    other = ObjectModel(box.vertices, box.faces, obj_id=tiny_run.obj_id)
    with pytest.raises(CheckpointError, match=r"last.pt: trained on mesh hierarchy"):
        PoseEstimator.load(tiny_run.run / "last.pt", objects={tiny_run.obj_id: other})


def test_train_resume_from_a_truncated_checkpoint_is_a_one_line_error(tiny_run, tmp_path, capsys):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(tiny_run.run, run)
    data = (run / "last.pt").read_bytes()
    (run / "last.pt").write_bytes(data[: len(data) // 3])
    assert train_cli.main(["--out", str(run), "--resume", "--epochs", "2", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert re.search(r"last.pt: truncated or corrupt checkpoint", err), err
    assert len(err.splitlines()) == 1


def test_predict_with_a_truncated_checkpoint_is_a_one_line_error(tiny_run, tmp_path, capfd):
    from pymeshpose.data.bop import save_camera, save_image

    truncated = tmp_path / "cut.pt"
    truncated.write_bytes((tiny_run.run / "last.pt").read_bytes()[:3000])
    image, camera = tmp_path / "im.png", tmp_path / "camera.json"
    save_image(image, np.zeros((H, W, 3), np.uint8))
    save_camera(camera, {"K": K, "width": W, "height": H})
    rc = predict_cli.main(
        [
            "--checkpoint",
            str(truncated),
            "--image",
            str(image),
            "--camera",
            str(camera),
            "--box",
            str(tiny_run.obj_id),
            "0",
            "0",
            "20",
            "20",
        ]
    )
    err = capfd.readouterr().err.strip()
    assert rc == 2 and "cut.pt: truncated or corrupt checkpoint" in err and len(err.splitlines()) == 1, err
