import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from pymeshpose import PoseEstimator
from pymeshpose.data.demo_object import DEMO_CAMERA, write_demo_dataset
from pymeshpose.data.objects import ObjectModel
from pymeshpose.models import release
from pymeshpose.models.detector import CenterNetDetector
from pymeshpose.models.release import (
    RELEASE_FORMAT,
    CheckpointError,
    DetectorRelease,
    PoseRelease,
    export_detector_release,
    export_pose_release,
    load_release,
    resolve_checkpoints,
)
from pymeshpose.train import load_checkpoint, save_checkpoint
from pymeshpose.train.checkpoint import rng_state

K = DEMO_CAMERA["K"]
DETECTIONS = [{"obj_id": 1, "box": (100.0, 80.0, 200.0, 170.0), "score": 0.9}, {"obj_id": 1, "box": (20, 30, 90, 110)}]


@pytest.fixture(scope="module")
def image():
    return np.random.default_rng(0).integers(0, 256, (DEMO_CAMERA["height"], DEMO_CAMERA["width"], 3), np.uint8)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """A BOP root with the demo object (``demo/models``)."""
    root = tmp_path_factory.mktemp("release_data")
    write_demo_dataset(root)
    return root


@pytest.fixture(scope="module")
def checkpoint(dataset, tmp_path_factory, fresh_checkpoint) -> Path:
    """A training checkpoint of a small network (ROI 32, 100-vertex mesh) with the training state a
    run carries: Adam moments, history, random states."""
    path = fresh_checkpoint(tmp_path_factory.mktemp("release_ckpt") / "best.pt", dataset, "demo", 1)
    state = load_checkpoint(path)
    torch.manual_seed(1)
    # trained-looking BatchNorm statistics, so that float16 rounding of them shows
    for name, t in state["model"].items():
        if name.endswith("running_mean"):
            t.copy_(0.1 * torch.randn_like(t))
        elif name.endswith("running_var"):
            t.copy_(0.5 + torch.rand_like(t))
    moments = {
        i: {"step": torch.tensor(10.0), "exp_avg": torch.randn_like(t), "exp_avg_sq": torch.rand_like(t)}
        for i, t in enumerate(v for v in state["model"].values() if v.is_floating_point())
    }
    state.update(
        optimizer={"state": moments, "param_groups": [{"lr": 1e-3, "params": list(moments)}]},
        rng=[rng_state()],
        history=[{"epoch": 1, "loss": 1.0}],
        best={"epoch": 1},
        epoch=1,
    )
    state.pop("format_version")
    save_checkpoint(path, state)
    return path


@pytest.fixture(scope="module")
def releases(checkpoint, tmp_path_factory) -> dict[bool, Path]:
    out = tmp_path_factory.mktemp("releases")
    return {half: export_pose_release(checkpoint, out / f"half_{half}.pt", half=half) for half in (True, False)}


@pytest.fixture(scope="module")
def bare(checkpoint, tmp_path_factory) -> Path:
    """The float16 release of ``checkpoint`` without the object's mesh."""
    return export_pose_release(checkpoint, tmp_path_factory.mktemp("bare") / "bare.pt", include_mesh=False)


def _tensors(value, where: str = ""):
    """(where, tensor) of every tensor in a release file's nested dicts and lists."""
    if torch.is_tensor(value):
        yield where, value
    elif isinstance(value, dict):
        for k, v in value.items():
            yield from _tensors(v, f"{where}/{k}")
    elif isinstance(value, (list, tuple)):
        for k, v in enumerate(value):
            yield from _tensors(v, f"{where}/{k}")


def _detector_file(path: Path, seed: int = 0) -> Path:
    """A detector file as ``pymeshpose train --detector`` writes it (fresh weights, trained-looking BN stats)."""
    torch.manual_seed(seed)
    det = CenterNetDetector([1], input_size=(64, 48))
    for m in det.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.normal_(0.0, 0.1)
            m.running_var.uniform_(0.5, 1.5)
    torch.save(
        {"detector": {"object_ids": [1], "input_size": [64, 48], "state_dict": det.state_dict(), "epoch": 3}}, path
    )
    return path


def _write_double_ply(path: Path, model: ObjectModel) -> None:
    """An ASCII PLY with float64 coordinates and vertex colours (trimesh writes float32 ones)."""
    header = [
        "ply",
        "format ascii 1.0",
        f"element vertex {model.num_vertices}",
        "property double x",
        "property double y",
        "property double z",
        "property uchar red",
        "property uchar green",
        "property uchar blue",
        f"element face {model.num_faces}",
        "property list uchar int vertex_indices",
        "end_header",
    ]
    rows = [
        " ".join([*(repr(float(x)) for x in v), *(str(int(c)) for c in col)])
        for v, col in zip(model.vertices, model.colors)
    ]
    rows += ["3 " + " ".join(str(int(i)) for i in f) for f in model.faces]
    path.write_text("\n".join(header + rows) + "\n")


class TestPoseRelease:
    @pytest.mark.parametrize("half", [True, False], ids=["float16", "float32"])
    def test_predicts_what_the_checkpoint_does(self, checkpoint, releases, image, half):
        expected = PoseEstimator.load(checkpoint).predict(image, K, DETECTIONS)
        got = PoseEstimator.load(releases[half]).predict(image, K, DETECTIONS)
        assert len(got) == len(expected) == 2
        for a, b in zip(expected, got):
            if not half:
                for name in ("R", "t", "mesh", "mask", "heatmap", "centroid"):
                    np.testing.assert_array_equal(getattr(b, name), getattr(a, name), err_msg=name)
                assert a.residual == b.residual and a.score == b.score
                continue
            # float16 weights: relative error <= 2^-11 per weight
            np.testing.assert_allclose(b.R, a.R, atol=3e-3)
            np.testing.assert_allclose(b.t, a.t, atol=1e-3 * np.linalg.norm(a.t))
            np.testing.assert_allclose(b.mesh, a.mesh, atol=2e-3 * np.abs(a.mesh).max())
            np.testing.assert_allclose(b.mask, a.mask, atol=1e-3)
            np.testing.assert_allclose(b.centroid, a.centroid, atol=0.05)
            assert b.residual == pytest.approx(a.residual, rel=1e-3)

    def test_a_network_with_the_rotation_head_round_trips(self, dataset, image, tmp_path, fresh_checkpoint):
        ckpt = fresh_checkpoint(tmp_path / "head.pt", dataset, "demo", 1, lambda_r=1.0)
        path = export_pose_release(ckpt, tmp_path / "head_release.pt", half=False)
        assert "graphcnn.rotation_head.weight" in torch.load(path, weights_only=True)["model"]
        assert load_release(path).config["lambda_r"] == 1.0
        expected = PoseEstimator.load(ckpt).predict(image, K, DETECTIONS)
        got = PoseEstimator.load(path).predict(image, K, DETECTIONS)
        for a, b in zip(expected, got, strict=True):
            np.testing.assert_array_equal(b.R, a.R)
            np.testing.assert_array_equal(b.t, a.t)

    def test_holds_no_training_state_and_is_smaller(self, checkpoint, releases):
        state = torch.load(releases[True], weights_only=True)
        assert set(state) == {
            "format",
            "release_version",
            "kind",
            "precision",
            "obj_id",
            "fingerprint",
            "config",
            "model",
            "hierarchy",
            "object",
        }
        assert state["format"] == RELEASE_FORMAT and state["kind"] == "pose" and state["precision"] == "float16"
        assert state["object"]["mesh_included"] is True
        trained = torch.load(checkpoint, weights_only=True)
        assert state["fingerprint"] == trained["fingerprint"] and state["config"] == trained["config"]
        weights = state["model"]
        assert weights.keys() == trained["model"].keys()
        assert weights["graphcnn.encoder.fc.weight"].dtype == torch.float16
        assert next(v for k, v in weights.items() if k.endswith("running_var")).dtype == torch.float16
        # the constant geometry stays as trained, integer buffers untouched
        assert weights["canonical"].dtype == torch.float32 and weights["graphcnn.diameter"].dtype == torch.float32
        for name, t in trained["model"].items():
            if not t.is_floating_point():
                assert weights[name].dtype == t.dtype and torch.equal(weights[name], t), name
        assert releases[True].stat().st_size < 0.5 * checkpoint.stat().st_size
        assert releases[True].stat().st_size < releases[False].stat().st_size
        assert torch.load(releases[False], weights_only=True)["model"]["graphcnn.encoder.fc.weight"].dtype == (
            torch.float32
        )

    def test_loads_with_no_dataset_on_disk(self, dataset, checkpoint, tmp_path, image):
        shutil.copytree(dataset / "demo" / "models", tmp_path / "models")
        path = export_pose_release(checkpoint, tmp_path / "ape.pt", models_dir=tmp_path / "models")
        original = ObjectModel.from_bop(tmp_path / "models", 1)
        shutil.rmtree(tmp_path / "models")
        loaded = load_release(path)
        assert isinstance(loaded, PoseRelease) and loaded.obj_id == 1 and loaded.precision == "float16"
        assert loaded.mesh_included and loaded.mesh_hash == original.content_hash()
        model = loaded.object
        np.testing.assert_array_equal(model.vertices, original.vertices)
        np.testing.assert_array_equal(model.faces, original.faces)
        np.testing.assert_array_equal(model.colors, original.colors)
        assert model.diameter == original.diameter and model.content_hash() == original.content_hash()
        np.testing.assert_array_equal(model.symmetries, original.symmetries)
        est = PoseEstimator.load(path)
        assert est.obj_ids == (1,) and est.detector is None
        assert est.mesh_faces(1).shape[1] == 3 and est.mesh_vertices(1).shape[0] == loaded.hierarchy.num_vertices[0]
        poses = est.predict(image, K, DETECTIONS)
        assert len(poses) == 2 and poses[0].mesh_camera().shape == (est.mesh_vertices(1).shape[0], 3)

    def test_symmetries_colors_and_float64_vertices_round_trip(self, tmp_path, fresh_checkpoint):
        from pymeshpose.data.bop import save_models_info
        from pymeshpose.data.demo_object import make_demo_object

        # vertices float32 cannot hold exactly (the demo mesh scaled, written as doubles), symmetries
        demo = make_demo_object(subdivisions=2)
        sym = ObjectModel(
            demo.vertices * 1.1,
            demo.faces,
            colors=demo.colors,
            obj_id=1,
            symmetries_discrete=[np.diag([-1.0, -1.0, 1.0, 1.0])],
            symmetries_continuous=[{"axis": [0, 0, 1], "offset": [0, 0, 5]}],
        )
        models = tmp_path / "sym" / "models"
        models.mkdir(parents=True)
        _write_double_ply(models / "obj_000001.ply", sym)
        save_models_info(models / "models_info.json", {1: sym.model_info()})
        original = ObjectModel.from_bop(models, 1)
        ckpt = fresh_checkpoint(tmp_path / "sym.pt", tmp_path, "sym", 1)
        path = export_pose_release(ckpt, tmp_path / "sym_release.pt")
        assert torch.load(path, weights_only=True)["object"]["vertices"].dtype == torch.float64
        model = load_release(path).object
        np.testing.assert_array_equal(model.vertices, original.vertices)
        np.testing.assert_array_equal(model.colors, original.colors)
        np.testing.assert_array_equal(model.symmetries_discrete, original.symmetries_discrete)
        np.testing.assert_array_equal(model.symmetries, original.symmetries)
        assert model.is_symmetric and len(model.symmetries_continuous) == 1
        # without the mesh: the same diameter and symmetries on the level-0 mesh
        bare = load_release(export_pose_release(ckpt, tmp_path / "sym_bare.pt", include_mesh=False)).object
        assert bare.num_vertices < original.num_vertices and bare.diameter == original.diameter
        np.testing.assert_array_equal(bare.symmetries_discrete, original.symmetries_discrete)
        for got, expected in zip(bare.symmetries_continuous, original.symmetries_continuous, strict=True):
            np.testing.assert_array_equal(got["axis"], expected["axis"])
            np.testing.assert_array_equal(got["offset"], expected["offset"])
        np.testing.assert_array_equal(bare.symmetries, original.symmetries)

    def test_a_given_model_must_be_the_exported_mesh(self, dataset, releases):
        box = trimesh.creation.box(extents=(30, 40, 50)).subdivide()
        other = ObjectModel(box.vertices, box.faces, obj_id=1)
        with pytest.raises(CheckpointError, match=r"half_True.pt: exported with another mesh of object 1"):
            PoseEstimator.load(releases[True], objects={1: other})
        est = PoseEstimator.load(releases[True], models_dir=dataset / "demo" / "models")
        assert est.object(1).source.endswith("obj_000001.ply")  # the dataset's model, as eval uses
        with pytest.raises(FileNotFoundError, match="obj_000001.ply"):
            PoseEstimator.load(releases[True], models_dir=dataset)

    def test_a_release_without_the_mesh_holds_no_copy_of_it(self, dataset, releases, bare):
        original = ObjectModel.from_bop(dataset / "demo" / "models", 1)
        full_rows = {original.num_vertices, original.num_faces}
        state = torch.load(bare, weights_only=True)
        entry = state["object"]
        assert set(entry) == {"mesh_included", "diameter", "symmetries_discrete", "symmetries_continuous", "mesh_hash"}
        assert entry["mesh_included"] is False and entry["mesh_hash"] == original.content_hash()
        assert entry["diameter"] == original.diameter
        assert original.num_vertices > state["hierarchy"]["vertices_0"].shape[0]  # the check below means something
        for where, t in _tensors(state):
            assert t.dim() == 0 or t.shape[0] not in full_rows, (where, tuple(t.shape))
        # the full release holds the model: the same walk finds it there
        with_mesh = dict(_tensors(torch.load(releases[True], weights_only=True)))
        assert with_mesh["/object/vertices"].shape == (original.num_vertices, 3)
        assert bare.stat().st_size < releases[True].stat().st_size

    def test_a_release_without_the_mesh_loads_alone(self, dataset, releases, bare, image, tmp_path):
        shutil.copy(bare, tmp_path / "ape.pt")  # no models folder beside it, none given
        loaded = load_release(tmp_path / "ape.pt")
        original = ObjectModel.from_bop(dataset / "demo" / "models", 1)
        assert not loaded.mesh_included and loaded.mesh_hash == original.content_hash()
        model = loaded.object
        np.testing.assert_array_equal(model.vertices, loaded.hierarchy.vertices[0].numpy())
        np.testing.assert_array_equal(model.faces, loaded.hierarchy.faces[0].numpy())
        assert model.colors is None and model.obj_id == 1 and "no mesh stored" in model.source
        # the stored diameter, not the level-0 mesh's own
        assert model.diameter == original.diameter
        np.testing.assert_array_equal(model.symmetries, original.symmetries)
        est = PoseEstimator.load(tmp_path / "ape.pt")
        full = PoseEstimator.load(releases[True])
        # the network's canonical mesh is that mesh in float32
        np.testing.assert_allclose(est.object(1).vertices, est.mesh_vertices(1), rtol=0, atol=1e-5)
        np.testing.assert_array_equal(est.mesh_faces(1), full.mesh_faces(1))
        got, expected = est.predict(image, K, DETECTIONS), full.predict(image, K, DETECTIONS)
        assert len(got) == len(expected) == 2
        for a, b in zip(expected, got):
            # the network and R do not depend on the model; t is lifted with the level-0 mesh's hull
            for name in ("R", "R_allo", "mesh", "mask", "heatmap", "centroid"):
                np.testing.assert_array_equal(getattr(b, name), getattr(a, name), err_msg=name)
            assert a.residual == b.residual and a.reconstruction_score == b.reconstruction_score
            # the silhouette score renders the pose, whose distance moves by that little
            assert b.score == pytest.approx(a.score, abs=0.02)
            np.testing.assert_allclose(b.t / np.linalg.norm(b.t), a.t / np.linalg.norm(a.t), atol=1e-12)
            assert np.linalg.norm(b.t - a.t) < 0.02 * np.linalg.norm(a.t)

    def test_a_release_without_the_mesh_with_models_dir(self, dataset, releases, bare, image):
        est = PoseEstimator.load(bare, models_dir=dataset / "demo" / "models")
        assert est.object(1).source.endswith("obj_000001.ply") and est.object(1).colors is not None
        # the same float16 weights and the same model as the full release: the same poses
        expected = PoseEstimator.load(releases[True]).predict(image, K, DETECTIONS)
        got = est.predict(image, K, DETECTIONS)
        assert len(got) == len(expected) == 2
        for a, b in zip(expected, got):
            for name in ("R", "t", "mesh", "mask", "centroid"):
                np.testing.assert_array_equal(getattr(b, name), getattr(a, name), err_msg=name)
            assert a.score == b.score

    def test_a_release_without_the_mesh_checks_a_given_model(self, dataset, bare):
        box = trimesh.creation.box(extents=(30, 40, 50)).subdivide()
        with pytest.raises(CheckpointError, match=r"bare.pt: exported with another mesh of object 1"):
            PoseEstimator.load(bare, objects={1: ObjectModel(box.vertices, box.faces, obj_id=1)})
        # the hash is the full model's: not even the network's own output mesh passes for it
        level0 = load_release(bare).object
        with pytest.raises(CheckpointError, match=r"bare.pt: exported with another mesh of object 1"):
            PoseEstimator.load(bare, objects={1: ObjectModel(level0.vertices, level0.faces, obj_id=1)})
        original = ObjectModel.from_bop(dataset / "demo" / "models", 1)
        assert PoseEstimator.load(bare, objects={1: original}).object(1) is original

    def test_bad_files_name_the_file(self, checkpoint, releases, tmp_path):
        good = releases[True]
        truncated = tmp_path / "truncated.pt"
        truncated.write_bytes(good.read_bytes()[:4000])
        with pytest.raises(CheckpointError, match=r"truncated.pt: truncated or corrupt"):
            load_release(truncated)
        with pytest.raises(CheckpointError, match=r"truncated.pt: truncated or corrupt"):
            PoseEstimator.load(truncated)
        with pytest.raises(CheckpointError, match=r"best.pt: not a pymeshpose release file"):
            load_release(checkpoint)
        state = torch.load(good, weights_only=True)
        cases = {
            "newer.pt": ({**state, "release_version": 2}, "release format version 2"),
            "kind.pt": ({**state, "kind": "other"}, "release kind"),
            "nohier.pt": ({k: v for k, v in state.items() if k != "hierarchy"}, "incomplete or corrupt release file"),
            "mesh.pt": (
                {**state, "object": {**state["object"], "vertices": state["object"]["vertices"] + 1}},
                "stored mesh of object 1 is corrupt",
            ),
            "weights.pt": (
                {**state, "model": {k: v for k, v in state["model"].items() if k != "canonical"}},
                "weights do not fit the network",
            ),
            "fingerprint.pt": ({**state, "fingerprint": "0" * 64}, "not the one the network was trained on"),
        }
        for name, (content, match) in cases.items():
            torch.save(content, tmp_path / name)
            with pytest.raises(CheckpointError, match=rf"{name}: .*{match}"):
                PoseEstimator.load(tmp_path / name)
        with pytest.raises(CheckpointError, match=r"half_True.pt: a release file .*not a training checkpoint"):
            load_checkpoint(good)
        with pytest.raises(CheckpointError, match="already a release file"):
            export_pose_release(good, tmp_path / "again.pt")

    def test_export_errors(self, checkpoint, dataset, tmp_path):
        with pytest.raises(FileNotFoundError, match=r"obj_000001.ply"):
            export_pose_release(checkpoint, tmp_path / "x.pt", models_dir=tmp_path)
        with pytest.raises(CheckpointError, match=r"nope.pt: no such checkpoint file"):
            export_pose_release(tmp_path / "nope.pt", tmp_path / "x.pt")
        det = _detector_file(tmp_path / "det.pt")
        with pytest.raises(CheckpointError, match=r"det.pt: not a pose network's training checkpoint"):
            export_pose_release(det, tmp_path / "x.pt")
        run = {
            "format_version": 1,
            "obj_id": 1,
            "fingerprint": "",
            "model": {},
            "config": {"kind": "detector", "obj_ids": [1]},
        }
        torch.save(run, tmp_path / "detrun.pt")
        with pytest.raises(CheckpointError, match=r"detrun.pt: a detector's training checkpoint"):
            export_pose_release(tmp_path / "detrun.pt", tmp_path / "x.pt")
        assert not (tmp_path / "x.pt").exists()


class TestDetectorRelease:
    @pytest.mark.parametrize("half", [True, False], ids=["float16", "float32"])
    def test_detector_file_round_trip(self, checkpoint, tmp_path, half):
        source = _detector_file(tmp_path / "detector.pt")
        path = export_detector_release(source, tmp_path / "det_release.pt", half=half)
        state = torch.load(path, weights_only=True)
        assert state["format"] == RELEASE_FORMAT and state["kind"] == "detector"
        entry = state["detector"]
        assert entry["object_ids"] == [1] and entry["input_size"] == [64, 48] and entry["epoch"] == 3
        dtypes = {v.dtype for v in entry["state_dict"].values() if v.is_floating_point()}
        assert dtypes == {torch.float16 if half else torch.float32}
        assert entry["state_dict"]["object_ids"].dtype == torch.int64
        loaded = load_release(path)
        assert isinstance(loaded, DetectorRelease)
        assert all(v.dtype != torch.float16 for v in loaded.detector["state_dict"].values())
        x = torch.rand(1, 3, 48, 64, generator=torch.Generator().manual_seed(0))
        expected = PoseEstimator.load(checkpoint, detector=source).detector(x)
        got = PoseEstimator.load(checkpoint, detector=path).detector(x)
        for key in ("heatmap", "size", "offset"):
            if half:
                torch.testing.assert_close(got[key], expected[key], atol=2e-2, rtol=2e-2)
            else:
                torch.testing.assert_close(got[key], expected[key], atol=0, rtol=0)

    def test_from_a_detector_training_checkpoint(self, tmp_path):
        torch.manual_seed(0)
        det = CenterNetDetector([1, 5], input_size=(64, 48))
        run = {
            "format_version": 1,
            "obj_id": 1,
            "fingerprint": "",
            "epoch": 7,
            "model": det.state_dict(),
            "config": {"kind": "detector", "obj_ids": [1, 5], "input_width": 64, "input_height": 48},
            "optimizer": {},
            "rng": [],
            "history": [],
        }
        torch.save(run, tmp_path / "best.pt")
        path = export_detector_release(tmp_path / "best.pt", tmp_path / "det.pt")
        entry = torch.load(path, weights_only=True)["detector"]
        assert entry["object_ids"] == [1, 5] and entry["input_size"] == [64, 48] and entry["epoch"] == 7
        assert set(torch.load(path, weights_only=True)) == {
            "format",
            "release_version",
            "kind",
            "precision",
            "detector",
        }
        est = PoseEstimator.load(path)  # a detector release alone: detection only
        assert est.obj_ids == () and est.detector.object_ids.tolist() == [1, 5]

    def test_errors(self, checkpoint, releases, tmp_path):
        with pytest.raises(CheckpointError, match="best.pt: neither a detector file"):
            export_detector_release(checkpoint, tmp_path / "x.pt")
        torch.save({"detector": {"object_ids": [1], "input_size": [64, 48], "state_dict": {}}}, tmp_path / "bad.pt")
        with pytest.raises(CheckpointError, match="bad.pt: unusable 'detector' entry"):
            export_detector_release(tmp_path / "bad.pt", tmp_path / "x.pt")
        with pytest.raises(CheckpointError, match="half_True.pt: a pose network's release file, not a detector"):
            PoseEstimator.load(checkpoint, detector=releases[True])
        assert not (tmp_path / "x.pt").exists()


class TestShippedSets:
    @pytest.fixture()
    def weights(self, tmp_path, monkeypatch, releases):
        root = tmp_path / "weights"
        (root / "lmo").mkdir(parents=True)
        shutil.copy(releases[True], root / "lmo" / "obj_000001.pt")
        (root / "lmo" / "notes.txt").write_text("not a release file")
        export_detector_release(_detector_file(tmp_path / "d.pt"), root / "lmo" / "detector.pt")
        (root / "detonly").mkdir()
        shutil.copy(root / "lmo" / "detector.pt", root / "detonly" / "detector.pt")
        (root / "empty").mkdir()
        monkeypatch.setattr(release, "WEIGHTS_ROOT", root)
        return root

    def test_a_name_loads_the_set(self, weights, image):
        assert release.shipped_sets() == ["detonly", "empty", "lmo"]
        paths, detector = resolve_checkpoints("lmo")
        assert paths == [weights / "lmo" / "obj_000001.pt"] and detector == weights / "lmo" / "detector.pt"
        est = PoseEstimator.load("lmo")
        assert est.obj_ids == (1,) and est.detector is not None and est.detector.object_ids.tolist() == [1]
        assert len(est.predict(image, K, DETECTIONS)) == 2
        assert PoseEstimator.load(["lmo"]).obj_ids == (1,)

    def test_a_set_with_only_a_detector_loads_for_detection(self, weights, image):
        est = PoseEstimator.load("detonly")
        assert est.obj_ids == () and est.detector is not None
        est.detect(image)
        assert est.predict(image, K, DETECTIONS) == []

    def test_unknown_names_and_paths(self, weights, tmp_path, monkeypatch):
        with pytest.raises(
            ValueError,
            match=r"'lmo2' is neither a file nor a shipped model set; shipped sets: "
            r"detonly, empty, lmo",
        ):
            PoseEstimator.load("lmo2")
        with pytest.raises(ValueError, match=r"'empty' .* holds no release file"):
            PoseEstimator.load("empty")
        with pytest.raises(CheckpointError, match=r"lmo2.pt: no such checkpoint file"):
            PoseEstimator.load("lmo2.pt")
        # an existing path is a path, whatever its name
        monkeypatch.chdir(tmp_path)
        Path("lmo").write_bytes(b"not a checkpoint")
        with pytest.raises(CheckpointError, match=r"^lmo: "):
            PoseEstimator.load("lmo")
        monkeypatch.setattr(release, "WEIGHTS_ROOT", tmp_path / "none")
        with pytest.raises(ValueError, match=r"shipped sets: none"):
            PoseEstimator.load("abc")

    def test_the_weights_root_is_inside_the_package(self):
        import pymeshpose

        assert release.WEIGHTS_ROOT == Path(pymeshpose.__file__).resolve().parent / "weights"
