import json
import os
import shutil

import cv2
import numpy as np
import pytest

from pymeshpose.data.bop import (
    BopDataset,
    BopWriter,
    gt_info_from_masks,
    load_bop_results,
    load_camera,
    load_depth,
    load_image,
    load_json,
    load_mask,
    load_models_info,
    load_scene_camera,
    load_scene_gt,
    load_scene_gt_info,
    load_targets,
    orthonormalize,
    save_bop_results,
    save_camera,
    save_depth,
    save_image,
    save_json,
    save_mask,
    save_models_info,
    save_scene_camera,
    save_scene_gt,
    save_scene_gt_info,
    save_targets,
)
from pymeshpose.data.objects import ObjectModel


@pytest.fixture(scope="module")
def lmo(shared_data):
    return BopDataset(shared_data, "lmo", "test")


@pytest.fixture()
def lmo_copy(shared_data, tmp_path):
    """The LM-O annotations (no images) copied into tmp_path/lmo, to break."""
    src = shared_data / "lmo"
    dst = tmp_path / "lmo"
    (dst / "test" / "000002").mkdir(parents=True)
    for name in ("camera.json", "test_targets_bop19.json"):
        shutil.copy(src / name, dst / name)
    for name in ("scene_gt.json", "scene_camera.json", "scene_gt_info.json"):
        shutil.copy(src / "test" / "000002" / name, dst / "test" / "000002" / name)
    return dst


def _random_rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


class TestLmoReader:
    def test_counts(self, lmo, shared_data):
        # the counts of the files themselves (the shared copy: 383 instances, 50 images, 365 targets)
        raw_gt = json.loads((shared_data / "lmo/test/000002/scene_gt.json").read_text())
        raw_targets = json.loads((shared_data / "lmo/test_targets_bop19.json").read_text())
        assert len(lmo) == sum(len(v) for v in raw_gt.values()) == 383
        assert len(lmo.image_keys) == len(raw_gt) == 50
        assert lmo.scene_ids == (2,)
        targets = BopDataset(shared_data, "lmo", targets="bop19")
        assert len(targets) == len(targets.targets) == sum(t["inst_count"] for t in raw_targets) == 365
        assert len(list(targets.images())) == len({(t["scene_id"], t["im_id"]) for t in raw_targets}) == 50

    def test_instances_match_the_json(self, lmo, shared_data):
        raw_gt = json.loads((shared_data / "lmo/test/000002/scene_gt.json").read_text())
        raw_info = json.loads((shared_data / "lmo/test/000002/scene_gt_info.json").read_text())
        raw_cam = json.loads((shared_data / "lmo/test/000002/scene_camera.json").read_text())
        keys = sorted((int(k), j) for k, v in raw_gt.items() for j in range(len(v)))
        assert [(x.im_id, x.inst_id) for x in lmo] == keys
        for x in list(lmo)[::37]:
            gt, info = raw_gt[str(x.im_id)][x.inst_id], raw_info[str(x.im_id)][x.inst_id]
            assert x.scene_id == 2 and x.obj_id == gt["obj_id"]
            np.testing.assert_array_equal(x.t, gt["cam_t_m2c"])
            np.testing.assert_allclose(x.R, np.reshape(gt["cam_R_m2c"], (3, 3)), atol=0.02)
            np.testing.assert_array_equal(x.K, np.reshape(raw_cam[str(x.im_id)]["cam_K"], (3, 3)))
            np.testing.assert_array_equal(x.bbox_obj, info["bbox_obj"])
            np.testing.assert_array_equal(x.bbox_visib, info["bbox_visib"])
            assert x.visib_fract == info["visib_fract"] and x.px_count_valid == info["px_count_valid"]
            assert x.mask is None and x.mask_visib is None and x.depth is None

    def test_rotations_are_orthonormal(self, lmo):
        R = np.stack([x.R for x in lmo])
        np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
        np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)

    def test_projected_model_bbox_matches_bbox_obj(self, lmo, shared_data):
        models = {i: ObjectModel.from_bop(shared_data / "lmo" / "models", i) for i in (1, 5, 6, 8, 9, 10, 11, 12)}
        for x in lmo:
            cam = models[x.obj_id].vertices @ x.R.T + x.t
            uv = cam[:, :2] / cam[:, 2:] * np.diag(x.K)[:2] + x.K[:2, 2]
            lo, hi = uv.min(axis=0), uv.max(axis=0)
            box = x.bbox_obj
            np.testing.assert_allclose(lo, box[:2], atol=2.0)
            np.testing.assert_allclose(hi, box[:2] + box[2:], atol=2.0)

    def test_image_is_rgb(self, lmo):
        x = lmo[0]
        bgr = cv2.imread(str(x.rgb_path), cv2.IMREAD_COLOR)
        assert x.image.dtype == np.uint8 and x.image.shape == (480, 640, 3)
        np.testing.assert_array_equal(x.image, bgr[:, :, ::-1])

    def test_image_view(self, lmo):
        im = lmo.image(2, 3)
        assert (im.scene_id, im.im_id) == (2, 3)
        assert [x.inst_id for x in im.instances] == list(range(8))
        assert im.target_inst_ids == tuple(range(8))
        assert im.image.shape == (480, 640, 3)
        assert sum(len(i.instances) for i in lmo.images()) == len(lmo)
        with pytest.raises(KeyError, match="scene 2, image 4: not in"):
            lmo.image(2, 4)

    def test_filters(self, lmo, shared_data):
        eggbox = BopDataset(shared_data, "lmo", obj_ids=[10])
        assert len(eggbox) == sum(x.obj_id == 10 for x in lmo) > 0
        assert all(x.obj_id == 10 for x in eggbox)
        im = eggbox.image(*eggbox.image_keys[0])
        assert len(im.instances) > len(im.target_inst_ids) == 1
        targets = BopDataset(shared_data, "lmo", targets="bop19")
        chosen = {(x.im_id, x.obj_id) for x in targets}
        raw = load_targets(shared_data / "lmo" / "test_targets_bop19.json")
        assert chosen == {(t["im_id"], t["obj_id"]) for t in raw}

    def test_indexing(self, lmo):
        assert lmo[-1].inst_id == lmo[len(lmo) - 1].inst_id
        with pytest.raises(IndexError, match=r"index: expected in \[-383, 383\), got 383"):
            lmo[383]
        with pytest.raises(TypeError, match="index: expected an integer"):
            lmo["0"]

    def test_dataset_level_files(self, lmo):
        assert lmo.camera["width"] == 640 and lmo.camera["K"][0, 0] == 572.4114
        assert sorted(lmo.models_info) == [1, 5, 6, 8, 9, 10, 11, 12]


class TestMalformed:
    def _edit(self, path, fn):
        content = json.loads(path.read_text())
        fn(content)
        path.write_text(json.dumps(content))

    def test_short_rotation(self, lmo_copy):
        gt = lmo_copy / "test" / "000002" / "scene_gt.json"
        self._edit(gt, lambda c: c["3"][0]["cam_R_m2c"].pop())
        with pytest.raises(
            ValueError, match=r"scene_gt.json: image 3, instance 0: 'cam_R_m2c' expected 9 numbers, got 8"
        ):
            BopDataset(lmo_copy.parent, "lmo")

    @pytest.mark.parametrize(
        "edit,match",
        [
            (lambda c: c["36"][1].pop("obj_id"), r"image 36, instance 1: missing field 'obj_id'"),
            (
                lambda c: c["36"][1].update(cam_t_m2c=[1, 2, "x"]),
                r"image 36, instance 1: 'cam_t_m2c' expected numbers, got 'x'",
            ),
            (
                lambda c: c["36"][1].update(obj_id=1.5),
                r"image 36, instance 1: 'obj_id' expected an integer, got 1.5",
            ),
            (lambda c: c.update(abc=[]), r"expected integer image ids as keys, got 'abc'"),
            (lambda c: c.update({"3": {}}), r"image 3: expected a list of instances, got dict"),
        ],
    )
    def test_bad_scene_gt(self, lmo_copy, edit, match):
        self._edit(lmo_copy / "test" / "000002" / "scene_gt.json", edit)
        with pytest.raises(ValueError, match="scene_gt.json: " + match):
            BopDataset(lmo_copy.parent, "lmo")

    def test_invalid_json(self, lmo_copy):
        path = lmo_copy / "test" / "000002" / "scene_camera.json"
        path.write_text(path.read_text()[:-10])
        with pytest.raises(ValueError, match=r"scene_camera.json: invalid JSON"):
            BopDataset(lmo_copy.parent, "lmo")

    def test_camera_missing_an_image(self, lmo_copy):
        self._edit(lmo_copy / "test" / "000002" / "scene_camera.json", lambda c: c.pop("47"))
        with pytest.raises(ValueError, match=r"scene_camera.json: image 47: missing"):
            BopDataset(lmo_copy.parent, "lmo")

    def test_gt_info_count_mismatch(self, lmo_copy):
        self._edit(lmo_copy / "test" / "000002" / "scene_gt_info.json", lambda c: c["3"].pop())
        with pytest.raises(ValueError, match=r"scene_gt_info.json: image 3: expected 8 instances"):
            BopDataset(lmo_copy.parent, "lmo")

    def test_gt_info_bad_box(self, lmo_copy):
        self._edit(lmo_copy / "test" / "000002" / "scene_gt_info.json", lambda c: c["3"][2]["bbox_visib"].pop())
        with pytest.raises(ValueError, match=r"image 3, instance 2: 'bbox_visib' expected 4 integers, got 3"):
            BopDataset(lmo_copy.parent, "lmo")

    def test_missing_required_file(self, lmo_copy):
        os.remove(lmo_copy / "test" / "000002" / "scene_gt.json")
        with pytest.raises(FileNotFoundError, match=r"000002/scene_gt.json: file not found"):
            BopDataset(lmo_copy.parent, "lmo")
        with pytest.raises(FileNotFoundError, match=r"train_pbr: split folder not found"):
            BopDataset(lmo_copy.parent, "lmo", "train_pbr")

    def test_bad_targets(self, lmo_copy):
        path = lmo_copy / "test_targets_bop19.json"
        self._edit(path, lambda c: c.append({"scene_id": 2, "im_id": 99999, "obj_id": 1, "inst_count": 1}))
        with pytest.raises(ValueError, match=r"test_targets_bop19.json: target 365: scene 2, image 99999 is not in"):
            BopDataset(lmo_copy.parent, "lmo", targets="bop19")
        self._edit(path, lambda c: c[-1].update(im_id=3, inst_count=2))
        with pytest.raises(ValueError, match=r"target 365: 'inst_count' 2 exceeds the 1 instances of object 1"):
            BopDataset(lmo_copy.parent, "lmo", targets="bop19")

    def test_optional_parts_missing(self, lmo_copy):
        os.remove(lmo_copy / "test" / "000002" / "scene_gt_info.json")
        os.remove(lmo_copy / "camera.json")
        ds = BopDataset(lmo_copy.parent, "lmo")
        assert len(ds) == 383 and ds.camera is None and ds.models_info is None
        x = ds[0]
        assert x.bbox_obj is None and x.visib_fract is None and x.px_count_all is None
        assert x.rgb_path is None
        with pytest.raises(FileNotFoundError, match=r"scene 2, image 3: no image file rgb/000003"):
            _ = x.image
        # without visibility, targets take the first instances in scene_gt order
        assert len(BopDataset(lmo_copy.parent, "lmo", targets="bop19")) == 365

    def test_bad_models_info(self, tmp_path):
        path = tmp_path / "models_info.json"
        path.write_text(
            json.dumps(
                {
                    "3": {
                        "diameter": 1.0,
                        "min_x": 0,
                        "min_y": 0,
                        "min_z": 0,
                        "size_x": 1,
                        "size_y": 1,
                        "size_z": 1,
                        "symmetries_discrete": [[1, 0, 0]],
                    }
                }
            )
        )
        with pytest.raises(
            ValueError, match=r"object 3, discrete symmetry 0: 'symmetries_discrete' expected 16 numbers, got 3"
        ):
            load_models_info(path)
        path.write_text(json.dumps({"3": {"diameter": 1.0}}))
        with pytest.raises(ValueError, match=r"object 3: missing field 'min_x'"):
            load_models_info(path)
        with pytest.raises(ValueError, match=r"models_info\[3\]: missing 'min_x'"):
            save_models_info(path, {3: {"diameter": 1.0}})


def _write_synthetic(root, rng):
    """Two scenes written with BopWriter; returns what was written."""
    h, w = 24, 32
    written = {}
    with BopWriter(root, "synth", "train_pbr", image_ext=".png") as writer:
        for scene_id in (0, 7):
            for im_id in (0, 1, 12):
                n = int(rng.integers(1, 4))
                gts = [
                    {
                        "obj_id": int(rng.integers(1, 9)),
                        "cam_R_m2c": _random_rotation(rng),
                        "cam_t_m2c": rng.normal(size=3) * 100 + [0, 0, 800],
                    }
                    for _ in range(n)
                ]
                masks = [rng.random((h, w)) > 0.5 for _ in range(n)]
                visib = [m & (rng.random((h, w)) > 0.3) for m in masks]
                infos = [gt_info_from_masks(m, v) for m, v in zip(masks, visib)]
                image = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
                depth = rng.integers(0, 3000, (h, w)).astype(np.float64) * 0.1
                K = np.array([[500.0 + im_id, 0, 16.5], [0, 501.0, 12.25], [0, 0, 1]])
                writer.add_image(scene_id, im_id, image, K, gts, infos, masks, visib, depth=depth, depth_scale=0.1)
                written[(scene_id, im_id)] = dict(
                    gts=gts, masks=masks, visib=visib, infos=infos, image=image, depth=depth, K=K
                )
    return written


class TestWriterRoundTrip:
    def test_dataset_round_trip(self, tmp_path):
        rng = np.random.default_rng(0)
        written = _write_synthetic(tmp_path, rng)
        ds = BopDataset(tmp_path, "synth", "train_pbr")
        assert len(ds.image_keys) == 6
        assert len(ds) == sum(len(v["gts"]) for v in written.values())
        for x in ds:
            src = written[(x.scene_id, x.im_id)]
            gt, info = src["gts"][x.inst_id], src["infos"][x.inst_id]
            assert x.obj_id == gt["obj_id"]
            np.testing.assert_allclose(x.R, gt["cam_R_m2c"], atol=1e-14)
            np.testing.assert_array_equal(x.t, gt["cam_t_m2c"])
            np.testing.assert_array_equal(x.K, src["K"])
            np.testing.assert_array_equal(x.image, src["image"])
            np.testing.assert_array_equal(x.mask, src["masks"][x.inst_id])
            np.testing.assert_array_equal(x.mask_visib, src["visib"][x.inst_id])
            np.testing.assert_allclose(x.depth, src["depth"], atol=1e-4)
            np.testing.assert_array_equal(x.bbox_visib, info["bbox_visib"])
            assert x.visib_fract == info["visib_fract"] and x.px_count_all == info["px_count_all"]
        raw = load_scene_gt(tmp_path / "synth" / "train_pbr" / "000007" / "scene_gt.json")
        for im_id, gts in raw.items():
            for a, b in zip(gts, written[(7, im_id)]["gts"]):
                np.testing.assert_array_equal(a["cam_R_m2c"], b["cam_R_m2c"])

    def test_jpg_images(self, tmp_path):
        h, w = 48, 64
        image = np.zeros((h, w, 3), np.uint8)  # smooth, channel-distinct: red ramps right, blue down
        image[:, :, 0] = np.linspace(0, 255, w).astype(np.uint8)[None, :]
        image[:, :, 2] = np.linspace(0, 255, h).astype(np.uint8)[:, None]
        gt = [{"obj_id": 1, "cam_R_m2c": np.eye(3), "cam_t_m2c": np.array([0.0, 0, 500])}]
        with BopWriter(tmp_path, "synth", "train_pbr") as writer:
            writer.add_image(0, 0, image, np.eye(3), gt)
        x = BopDataset(tmp_path, "synth", "train_pbr")[0]
        assert x.rgb_path.name == "000000.jpg"
        assert np.abs(x.image.astype(float) - image).mean() < 3.0

    def test_resume_extends_a_scene(self, tmp_path):
        rng = np.random.default_rng(2)
        written = _write_synthetic(tmp_path, rng)
        with BopWriter(tmp_path, "synth", "train_pbr", image_ext=".png") as writer:
            g = written[(0, 0)]
            writer.add_image(0, 5, g["image"], g["K"], g["gts"], g["infos"])
        ds = BopDataset(tmp_path, "synth", "train_pbr")
        assert (0, 5) in ds.image_keys and len(ds.image_keys) == 7
        assert ds.image(0, 5).instances[0].mask is None

    def test_inconsistent_gt_info_is_refused(self, tmp_path):
        writer = BopWriter(tmp_path, "d", "s", image_ext=".png")
        K = np.eye(3)
        gt = [{"obj_id": 1, "cam_R_m2c": np.eye(3), "cam_t_m2c": np.zeros(3)}]
        writer.add_image(0, 0, None, K, gt, [gt_info_from_masks(np.ones((2, 2), bool), np.ones((2, 2), bool))])
        writer.add_image(0, 1, None, K, gt)
        with pytest.raises(ValueError, match="images \\[1\\] have no gt_info"):
            writer.flush()
        with pytest.raises(ValueError, match="masks: expected 1 entries"):
            writer.add_image(0, 2, None, K, gt, masks=[])

    def test_json_round_trips(self, tmp_path):
        rng = np.random.default_rng(3)
        scene_gt = {
            i: [{"obj_id": 2, "cam_R_m2c": _random_rotation(rng), "cam_t_m2c": rng.normal(size=3)}] for i in (0, 3, 10)
        }
        save_scene_gt(tmp_path / "gt.json", scene_gt)
        back = load_scene_gt(tmp_path / "gt.json")
        assert list(back) == [0, 3, 10]
        for i in scene_gt:
            np.testing.assert_array_equal(back[i][0]["cam_R_m2c"], scene_gt[i][0]["cam_R_m2c"])
            np.testing.assert_array_equal(back[i][0]["cam_t_m2c"], scene_gt[i][0]["cam_t_m2c"])
        cams = {
            0: {
                "cam_K": rng.normal(size=(3, 3)),
                "depth_scale": 0.25,
                "cam_R_w2c": _random_rotation(rng),
                "cam_t_w2c": rng.normal(size=3),
            },
            4: {"cam_K": np.eye(3)},
        }
        save_scene_camera(tmp_path / "cam.json", cams)
        back = load_scene_camera(tmp_path / "cam.json")
        assert back.keys() == cams.keys() and back[4].keys() == {"cam_K"}
        for k, v in cams[0].items():
            np.testing.assert_array_equal(back[0][k], v)
        infos = {1: [gt_info_from_masks(rng.random((5, 6)) > 0.5, rng.random((5, 6)) > 0.7)]}
        save_scene_gt_info(tmp_path / "info.json", infos)
        back = load_scene_gt_info(tmp_path / "info.json")
        for k, v in infos[1][0].items():
            np.testing.assert_array_equal(back[1][0][k], v)
        camera = {
            "K": np.array([[600.5, 0, 320.25], [0, 601.0, 240.0], [0, 0, 1]]),
            "width": 640,
            "height": 480,
            "depth_scale": 0.1,
        }
        save_camera(tmp_path / "camera.json", camera)
        back = load_camera(tmp_path / "camera.json")
        np.testing.assert_array_equal(back.pop("K"), camera.pop("K"))
        assert back == camera
        targets = [{"scene_id": 1, "im_id": 2, "obj_id": 3, "inst_count": 4}]
        save_targets(tmp_path / "targets.json", targets)
        assert load_targets(tmp_path / "targets.json") == targets
        info = {
            5: {
                "diameter": 1.5,
                "min_x": -1,
                "min_y": -2,
                "min_z": -3,
                "size_x": 2,
                "size_y": 4,
                "size_z": 6,
                "symmetries_continuous": [{"axis": np.array([0, 0, 1.0]), "offset": np.array([0, 0, 0.5])}],
            }
        }
        save_models_info(tmp_path / "models_info.json", info)
        back = load_models_info(tmp_path / "models_info.json")
        np.testing.assert_array_equal(back[5]["symmetries_continuous"][0]["offset"], [0, 0, 0.5])
        assert back[5]["size_z"] == 6

    def test_lmo_files_round_trip(self, shared_data, tmp_path):
        src = shared_data / "lmo" / "test" / "000002"
        for load, save, name in (
            (load_scene_gt, save_scene_gt, "scene_gt.json"),
            (load_scene_camera, save_scene_camera, "scene_camera.json"),
            (load_scene_gt_info, save_scene_gt_info, "scene_gt_info.json"),
        ):
            a = load(src / name)
            save(tmp_path / name, a)
            assert json.loads((tmp_path / name).read_text()) == json.loads((src / name).read_text())
        info = load_models_info(shared_data / "lmo" / "models" / "models_info.json")
        save_models_info(tmp_path / "models_info.json", info)
        assert json.loads((tmp_path / "models_info.json").read_text()) == json.loads(
            (shared_data / "lmo" / "models" / "models_info.json").read_text()
        )

    def test_saved_json_is_bop_layout(self, tmp_path):
        save_json(tmp_path / "a.json", {10: [1], 2: {"b": 1, "a": 2}})
        assert (tmp_path / "a.json").read_text() == '{\n  "2": {"a": 2, "b": 1},\n  "10": [1]\n}\n'
        with pytest.raises(ValueError):
            save_json(tmp_path / "b.json", {1: float("nan")})
        assert not (tmp_path / "b.json").exists()


class TestAtomicWrites:
    def test_interrupted_write_keeps_the_old_file(self, tmp_path, monkeypatch):
        path = tmp_path / "scene_gt.json"
        save_json(path, {1: "old"})

        def fail(src, dst):
            raise OSError("disk full")

        monkeypatch.setattr(os, "replace", fail)
        with pytest.raises(OSError, match="disk full"):
            save_json(path, {1: "new"})
        with pytest.raises(OSError, match="disk full"):
            save_image(tmp_path / "x.png", np.zeros((2, 2, 3), np.uint8))
        monkeypatch.undo()
        assert load_json(path) == {"1": "old"}
        assert sorted(p.name for p in tmp_path.iterdir()) == ["scene_gt.json"]


class TestImages:
    def test_image_round_trip_and_gray(self, tmp_path):
        rng = np.random.default_rng(0)
        im = rng.integers(0, 256, (5, 7, 3), dtype=np.uint8)
        save_image(tmp_path / "a.png", im)
        np.testing.assert_array_equal(load_image(tmp_path / "a.png"), im)
        np.testing.assert_array_equal(cv2.imread(str(tmp_path / "a.png"))[:, :, ::-1], im)
        gray = im[:, :, 0]
        save_image(tmp_path / "g.png", gray)
        np.testing.assert_array_equal(load_image(tmp_path / "g.png"), np.repeat(gray[:, :, None], 3, axis=2))
        cv2.imwrite(str(tmp_path / "d16.png"), (gray.astype(np.uint16) * 257))
        np.testing.assert_array_equal(load_image(tmp_path / "d16.png")[:, :, 1], gray)

    def test_mask_and_depth(self, tmp_path):
        m = np.zeros((4, 5), bool)
        m[1:3, 2:4] = True
        save_mask(tmp_path / "m.png", m)
        np.testing.assert_array_equal(load_mask(tmp_path / "m.png"), m)
        assert cv2.imread(str(tmp_path / "m.png"), cv2.IMREAD_UNCHANGED).max() == 255
        d = np.array([[0.0, 1.4, 65535], [2.6, 100, 7]])
        save_depth(tmp_path / "d.png", d)
        np.testing.assert_array_equal(load_depth(tmp_path / "d.png"), np.round(d))
        assert load_depth(tmp_path / "d.png").dtype == np.float32

    def test_bad_images(self, tmp_path):
        with pytest.raises(ValueError, match=r"image: expected \(H, W, 3\) or \(H, W\) uint8"):
            save_image(tmp_path / "a.png", np.zeros((2, 2, 3), np.float32))
        with pytest.raises(ValueError, match="expected an image extension"):
            save_image(tmp_path / "a.bmpx", np.zeros((2, 2, 3), np.uint8))
        with pytest.raises(ValueError, match=r"depth: expected finite values in \[0, 65535\]"):
            save_depth(tmp_path / "d.png", np.array([[-1.0, 2.0]]))
        with pytest.raises(ValueError, match=r"mask: expected \(H, W\) bool"):
            save_mask(tmp_path / "m.png", np.zeros((2, 2), np.uint8))
        (tmp_path / "broken.png").write_bytes(b"\x89PNG garbage")
        with pytest.raises(ValueError, match="broken.png: cannot decode the image"):
            load_image(tmp_path / "broken.png")
        with pytest.raises(FileNotFoundError, match="none.png: file not found"):
            load_mask(tmp_path / "none.png")


class TestResults:
    def test_round_trip(self, tmp_path):
        rng = np.random.default_rng(0)
        rows = [
            {
                "scene_id": int(rng.integers(0, 50)),
                "im_id": int(rng.integers(0, 1000)),
                "obj_id": 5,
                "score": float(rng.random()),
                "R": _random_rotation(rng),
                "t": rng.normal(size=3) * 300,
                "time": 0.125,
            }
            for _ in range(20)
        ]
        rows.append({"scene_id": 1, "im_id": 2, "obj_id": 3, "score": 1.0, "R": np.eye(3), "t": np.zeros(3)})
        save_bop_results(tmp_path / "r.csv", rows)
        back = load_bop_results(tmp_path / "r.csv")
        assert len(back) == len(rows) and back[-1]["time"] == -1.0
        for a, b in zip(back, rows):
            for k in ("scene_id", "im_id", "obj_id", "score"):
                assert a[k] == b[k]
            np.testing.assert_array_equal(a["R"], b["R"])
            np.testing.assert_array_equal(a["t"], b["t"])
        lines = (tmp_path / "r.csv").read_text().splitlines()
        assert lines[0] == "scene_id,im_id,obj_id,score,R,t,time"
        fields = lines[-1].split(",")
        assert fields[:4] == ["1", "2", "3", "1.0"] and len(fields[4].split()) == 9 and len(fields[5].split()) == 3

    def test_reads_bop_toolkit_output(self, tmp_path):
        # as bop_toolkit's save_bop_results writes it: header, no trailing newline
        text = (
            "scene_id,im_id,obj_id,score,R,t,time\n"
            "2,3,1,0.9,1.0 0.0 0.0 0.0 1.0 0.0 0.0 0.0 1.0,10.5 -3.25 900.0,0.05\n"
            "2,3,5,0.8,0 1 0 -1 0 0 0 0 1,1 2 3,0.05"
        )
        (tmp_path / "r.csv").write_text(text)
        back = load_bop_results(tmp_path / "r.csv")
        assert [r["obj_id"] for r in back] == [1, 5]
        np.testing.assert_array_equal(back[1]["R"], [[0, 1, 0], [-1, 0, 0], [0, 0, 1]])
        np.testing.assert_array_equal(back[0]["t"], [10.5, -3.25, 900.0])

    @pytest.mark.parametrize(
        "line,match",
        [
            ("2,3,1,0.9,1 0 0 0 1 0 0 0,1 2 3,0.1", r"line 2: 'R' expected 9 numbers, got 8"),
            ("2,3,1,0.9,1 0 0 0 1 0 0 0 1,1 2,0.1", r"line 2: 't' expected 3 numbers, got 2"),
            ("2,3,1,0.9,1 0 0 0 1 0 0 0 1,1 2 3", r"line 2: expected 7 comma-separated fields"),
            ("2,x,1,0.9,1 0 0 0 1 0 0 0 1,1 2 3,0.1", r"line 2: cannot parse a number"),
        ],
    )
    def test_malformed(self, tmp_path, line, match):
        (tmp_path / "r.csv").write_text("scene_id,im_id,obj_id,score,R,t,time\n" + line + "\n")
        with pytest.raises(ValueError, match=r"r.csv: " + match):
            load_bop_results(tmp_path / "r.csv")


class TestHelpers:
    def test_gt_info_from_masks(self):
        full = np.zeros((6, 8), bool)
        full[1:4, 2:7] = True
        visib = full.copy()
        visib[:, 5:] = False
        valid = np.ones_like(full)
        valid[1, 2] = False
        info = gt_info_from_masks(full, visib, valid)
        np.testing.assert_array_equal(info["bbox_obj"], [2, 1, 4, 2])
        np.testing.assert_array_equal(info["bbox_visib"], [2, 1, 2, 2])
        assert (info["px_count_all"], info["px_count_valid"], info["px_count_visib"]) == (15, 14, 9)
        assert info["visib_fract"] == pytest.approx(9 / 15)
        hidden = gt_info_from_masks(full, np.zeros_like(full))
        np.testing.assert_array_equal(hidden["bbox_visib"], [-1, -1, -1, -1])
        assert hidden["visib_fract"] == 0.0
        empty = gt_info_from_masks(np.zeros((2, 2), bool), np.zeros((2, 2), bool))
        assert empty["px_count_all"] == 0 and empty["visib_fract"] == 0.0

    def test_orthonormalize(self):
        rng = np.random.default_rng(0)
        R = np.stack([_random_rotation(rng) for _ in range(10)])
        np.testing.assert_allclose(orthonormalize(R), R, atol=1e-14)
        noisy = R + rng.normal(size=R.shape) * 1e-3
        out = orthonormalize(noisy)
        np.testing.assert_allclose(out @ out.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-13)
        np.testing.assert_allclose(out, R, atol=5e-3)
        assert np.linalg.det(orthonormalize(-np.eye(3))) == pytest.approx(1.0)
        with pytest.raises(ValueError, match=r"R: expected shape \(..., 3, 3\)"):
            orthonormalize(np.eye(2))
