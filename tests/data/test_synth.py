import json
import os

import cv2
import numpy as np
import pytest
import torch
import trimesh
from lmo_camera import K as K_LMO

from pymeshpose.data.bop import BopDataset, load_json, save_camera, save_models_info
from pymeshpose.data.objects import ObjectModel
from pymeshpose.data.synth import (
    Backgrounds,
    Lighting,
    Occlusion,
    PastedScenes,
    PoseRanges,
    RenderedScenes,
    image_rng,
    look_at_rotation,
    procedural_texture,
    random_shape_mask,
    sample_pose,
    synthesize,
)
from pymeshpose.geometry import ray_rotation
from pymeshpose.render import RenderObject, render

WIDTH, HEIGHT = 160, 120
K_TINY = np.array([[200.0, 0.0, 79.5], [0.0, 200.0, 59.5], [0.0, 0.0, 1.0]])
POSES = PoseRanges(distance=(300.0, 450.0), inside=1.0)


def _meshes():
    box = trimesh.creation.box((60.0, 40.0, 30.0))
    box = box.subdivide().subdivide()
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=25.0)
    cyl = trimesh.creation.cylinder(radius=15.0, height=70.0, sections=16)
    out = {}
    for obj_id, mesh in ((1, box), (2, sphere), (3, cyl)):
        v = np.asarray(mesh.vertices)
        colors = (np.clip((v - v.min(0)) / np.ptp(v, axis=0).clip(1e-9), 0, 1) * 200 + 40).astype(np.uint8)
        out[obj_id] = (v, np.asarray(mesh.faces), colors)
    return out


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory):
    """A 3-object BOP dataset 'tiny' (160x120 camera, small coloured meshes) under a fresh root."""
    root = tmp_path_factory.mktemp("bop")
    d = root / "tiny"
    save_camera(d / "camera.json", {"K": K_TINY, "width": WIDTH, "height": HEIGHT, "depth_scale": 1.0})
    info = {}
    (d / "models").mkdir(parents=True)
    for obj_id, (v, f, c) in _meshes().items():
        m = ObjectModel(v, f, colors=c, obj_id=obj_id)
        m.to_trimesh().export(d / "models" / f"obj_{obj_id:06d}.ply")
        info[obj_id] = m.model_info()
    save_models_info(d / "models" / "models_info.json", info)
    return root


def _tiny_objects(root):
    return {o: ObjectModel.from_bop(root / "tiny" / "models", o) for o in (1, 2, 3)}


def _files(split_dir):
    """relative path -> bytes of every image, mask and scene JSON (shards and the config excluded)."""
    out = {}
    for p in sorted(split_dir.rglob("*")):
        rel = p.relative_to(split_dir)
        if p.is_file() and rel.parts[-2:-1] != ("shards",) and p.name != "synth_config.json":
            out[str(rel)] = p.read_bytes()
    return out


def _synth(root, out, n, **kw):
    kw.setdefault("poses", POSES)
    kw.setdefault("occlusion", Occlusion(objects=(1, 1), shapes=(0, 1)))
    kw.setdefault("progress", False)
    return synthesize(root, "tiny", [1], out, n, **kw)


# ---------------------------------------------------------------------------------------------
# Random content
# ---------------------------------------------------------------------------------------------


class TestProceduralTexture:
    def test_seeded_shape_and_variety(self):
        a = procedural_texture(np.random.default_rng(1), 64, 48)
        b = procedural_texture(np.random.default_rng(1), 64, 48)
        assert a.shape == (48, 64, 3) and a.dtype == np.uint8
        np.testing.assert_array_equal(a, b)
        textures = [procedural_texture(np.random.default_rng(s), 64, 48) for s in range(12)]
        assert all(t.std() > 1.0 for t in textures)  # never a flat image
        assert len({t.tobytes() for t in textures}) == 12

    def test_bad_size(self):
        with pytest.raises(ValueError, match="width, height"):
            procedural_texture(np.random.default_rng(0), 0, 10)


class TestBackgrounds:
    def test_photographs(self, shared_data):
        bg = Backgrounds(80, 60, shared_data / "backgrounds")
        assert len(bg) == 37
        rng = np.random.default_rng(0)
        imgs = [bg.sample(rng) for _ in range(12)]
        assert all(i.shape == (60, 80, 3) and i.dtype == np.uint8 for i in imgs)
        rng = np.random.default_rng(0)
        again = [bg.sample(rng) for _ in range(12)]
        assert all(np.array_equal(a, b) for a, b in zip(imgs, again))

    def test_grayscale_and_huge(self, shared_data, tmp_path):
        gray = cv2.imread(str(shared_data / "backgrounds" / "coins.png"), cv2.IMREAD_UNCHANGED)
        assert gray.ndim == 2
        cv2.imwrite(str(tmp_path / "g.png"), gray)
        cv2.imwrite(str(tmp_path / "huge.png"), np.full((3000, 4000, 3), 77, np.uint8))
        bg = Backgrounds(64, 48, tmp_path)
        out = [bg.sample(np.random.default_rng(s)) for s in range(8)]
        assert all(o.shape == (48, 64, 3) for o in out)
        assert any((o == 77).all() for o in out)
        grey = [o for o in out if not (o == 77).all()]
        assert grey and all(np.array_equal(o[..., 0], o[..., 1]) for o in grey)
        huge = bg._cache[[p.name for p in bg.files].index("huge.png")]
        assert huge.shape[:2] == (96, 128)  # decoded once, reduced to twice the output size

    def test_procedural_without_folder(self):
        bg = Backgrounds(32, 24)
        assert len(bg) == 0 and bg.sample(np.random.default_rng(0)).shape == (24, 32, 3)

    def test_bad_folder(self, tmp_path):
        with pytest.raises(FileNotFoundError, match="backgrounds: no such folder"):
            Backgrounds(10, 10, tmp_path / "nope")
        (tmp_path / "notes.txt").write_text("x")
        with pytest.raises(ValueError, match="expected image files"):
            Backgrounds(10, 10, tmp_path)


def test_random_shape_mask_extent():
    for seed in range(20):
        m = random_shape_mask(np.random.default_rng(seed), 100, 100, (50.0, 40.0), 30.0)
        ys, xs = np.nonzero(m)
        assert m.sum() > 20
        assert np.hypot(xs - 50.0, ys - 40.0).max() <= 15.0 * np.sqrt(2) + 1  # rectangles reach the corners


class TestPoses:
    def test_look_at_puts_origin_on_axis_and_z_up(self):
        rng = np.random.default_rng(0)
        for _ in range(20):
            a, e = rng.uniform(0, 2 * np.pi), rng.uniform(-1.4, 1.4)
            R = look_at_rotation(a, e, 0.0)
            np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
            assert np.linalg.det(R) == pytest.approx(1.0)
            c = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
            np.testing.assert_allclose(R @ -c, [0, 0, 1], atol=1e-12)  # camera at d c looks at the origin
            up = R @ np.array([0.0, 0.0, 1.0])
            assert up[1] < 0 and abs(up[0]) < 1e-12  # model +z points up in the image, no roll

    def test_inplane_rotates_about_optical_axis(self):
        R0, R1 = look_at_rotation(0.3, 0.5, 0.0), look_at_rotation(0.3, 0.5, 0.7)
        c, s = np.cos(0.7), np.sin(0.7)
        np.testing.assert_allclose(R1, np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ R0, atol=1e-12)

    def test_pole_is_defined(self):
        R = look_at_rotation(0.0, np.pi / 2, 0.0)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)

    def test_sample_pose_ranges(self):
        ranges = PoseRanges(distance=(600, 1200), elevation_deg=(10, 80), inplane_deg=(-30, 30), inside=1.0)
        rng = np.random.default_rng(3)
        for _ in range(200):
            R, t = sample_pose(rng, K_LMO, 640, 480, 50.0, ranges)
            d = np.linalg.norm(t)
            assert 600 <= d <= 1200
            uv = (K_LMO @ t)[:2] / t[2]
            margin = K_LMO[0, 0] * 50.0 / d
            assert margin - 1e-6 <= uv[0] <= 639 - margin + 1e-6 and margin - 1e-6 <= uv[1] <= 479 - margin + 1e-6
            cam = -R.T @ t  # camera centre in the model frame
            assert 10 - 1e-6 <= np.degrees(np.arcsin(cam[2] / d)) <= 80 + 1e-6
            R_a = ray_rotation(torch.from_numpy(uv), torch.tensor(K_LMO)).numpy().T @ R
            up = R_a[:, 2]  # the allocentric image of the model's z axis: the roll is the in-plane angle
            assert abs(np.degrees(np.arctan2(up[0], -up[1]))) <= 30 + 1e-6

    @pytest.mark.parametrize(
        "kwargs, match",
        [
            ({"distance": (0, 10)}, "distance"),
            ({"elevation_deg": (0, 100)}, "elevation_deg"),
            ({"inside": 2.0}, "inside"),
            ({"inplane_deg": (5, 1)}, "inplane_deg"),
        ],
    )
    def test_bad_ranges(self, kwargs, match):
        with pytest.raises(ValueError, match=match):
            PoseRanges(**kwargs)


def test_bad_occlusion_and_lighting():
    with pytest.raises(ValueError, match="objects: expected a \\(min, max\\) pair of integers"):
        Occlusion(objects=(0.5, 2))
    with pytest.raises(ValueError, match="object_distance"):
        Occlusion(object_distance=(0.5, 1.5))
    with pytest.raises(ValueError, match="cone_deg"):
        Lighting(cone_deg=120)


def test_image_rng_streams_are_independent():
    a = image_rng(0, 5).random(4)
    np.testing.assert_array_equal(a, image_rng(0, 5).random(4))
    assert not np.array_equal(a, image_rng(0, 6).random(4))
    assert not np.array_equal(a, image_rng(1, 5).random(4))


# ---------------------------------------------------------------------------------------------
# Scenes
# ---------------------------------------------------------------------------------------------


def _alone_depth(objects, R, t, obj_id):
    m = objects[obj_id]
    return render(RenderObject(m.vertices, m.faces, R, t), K_TINY, HEIGHT, WIDTH, outputs=("depth",)).depth


class TestRenderedScenes:
    def test_visible_masks_follow_depth_order(self, tiny_root):
        """Independent reference: each object rendered alone, nearest depth wins."""
        objects = _tiny_objects(tiny_root)
        gen = RenderedScenes(
            objects,
            [1],
            K_TINY,
            WIDTH,
            HEIGHT,
            Backgrounds(WIDTH, HEIGHT),
            poses=POSES,
            occlusion=Occlusion(objects=(2, 2), shapes=(0, 0)),
            seed=3,
        )
        fractions = []
        for index in range(6):
            img = gen(index)
            assert img.instances[0].obj_id == 1 and len(img.instances) == 3
            depths = np.stack([_alone_depth(objects, i.R, i.t, i.obj_id) for i in img.instances])
            depths[depths == 0] = np.inf
            nearest = depths.argmin(axis=0)
            for k, inst in enumerate(img.instances):
                np.testing.assert_array_equal(inst.mask, np.isfinite(depths[k]))
                ref = np.isfinite(depths[k]) & (nearest == k)
                assert (inst.mask_visib != ref).sum() <= 2  # ties at equal depth only
                assert inst.gt_info["px_count_visib"] == inst.mask_visib.sum()
                if inst.gt_info["px_count_all"]:
                    assert inst.gt_info["visib_fract"] == pytest.approx(
                        inst.mask_visib.sum() / inst.gt_info["px_count_all"]
                    )
            fractions.append(img.instances[0].gt_info["visib_fract"])
        assert min(fractions) < 0.95  # the occluders do occlude the target

    def test_shapes_remove_exactly_their_pixels(self, tiny_root):
        """Same index with and without shapes: same render, the shapes only hide what they paint over."""
        objects = _tiny_objects(tiny_root)
        kw = {"poses": POSES, "lighting": Lighting(), "seed": 11}
        bare = RenderedScenes(
            objects,
            [1],
            K_TINY,
            WIDTH,
            HEIGHT,
            Backgrounds(WIDTH, HEIGHT),
            occlusion=Occlusion(objects=(0, 0), shapes=(0, 0)),
            **kw,
        )
        shaped = RenderedScenes(
            objects,
            [1],
            K_TINY,
            WIDTH,
            HEIGHT,
            Backgrounds(WIDTH, HEIGHT),
            occlusion=Occlusion(objects=(0, 0), shapes=(2, 2), shape_offset=(0.0, 0.3)),
            **kw,
        )
        reduced = 0
        for index in range(6):
            a, b = bare(index), shaped(index)
            ia, ib = a.instances[0], b.instances[0]
            np.testing.assert_array_equal(ia.R, ib.R)
            np.testing.assert_array_equal(ia.mask, ib.mask)
            assert not (ib.mask_visib & ~ia.mask_visib).any()
            hidden = ia.mask_visib & ~ib.mask_visib
            changed = cv2.dilate((a.rgb != b.rgb).any(-1).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
            assert not (hidden & ~changed).any()
            assert ib.gt_info["visib_fract"] <= ia.gt_info["visib_fract"]
            reduced += ib.gt_info["visib_fract"] < ia.gt_info["visib_fract"] - 0.05
        assert reduced >= 3

    def test_object_pixels_come_from_the_render(self, tiny_root):
        objects = _tiny_objects(tiny_root)
        gen = RenderedScenes(
            objects,
            [2],
            K_TINY,
            WIDTH,
            HEIGHT,
            Backgrounds(WIDTH, HEIGHT),
            poses=POSES,
            occlusion=Occlusion(objects=(0, 0), shapes=(0, 0)),
            lighting=Lighting(ambient=(0.3, 0.3), diffuse=(0.7, 0.7), cone_deg=0.0),
            seed=0,
        )
        img = gen(0)
        inst = img.instances[0]
        m = objects[2]
        ref = render(
            RenderObject(m.vertices, m.faces, inst.R, inst.t, colors=m.colors, normals=m.normals),
            K_TINY,
            HEIGHT,
            WIDTH,
        )
        inner = cv2.erode(inst.mask_visib.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0  # off the softened edge
        assert inner.sum() > 50
        diff = np.abs(img.rgb.astype(int) - ref.rgb.astype(int))[inner]
        assert diff.max() <= 1  # the float32 mesh copy may round a colour by one level

    def test_source_poses(self, tiny_root):
        objects = _tiny_objects(tiny_root)
        R0, t0 = look_at_rotation(0.1, 0.4, 0.2), np.array([5.0, -3.0, 380.0])
        gen = RenderedScenes(
            objects,
            [1],
            K_TINY,
            WIDTH,
            HEIGHT,
            Backgrounds(WIDTH, HEIGHT),
            occlusion=Occlusion(objects=(0, 0), shapes=(0, 0)),
            source_poses=[[(1, R0, t0), (2, np.eye(3), np.array([0, 0, 400.0]))]],
            seed=0,
        )
        inst = gen(0).instances
        assert len(inst) == 1
        np.testing.assert_array_equal(inst[0].R, R0)
        np.testing.assert_array_equal(inst[0].t, t0)
        with pytest.raises(ValueError, match="source_poses: no source image holds"):
            RenderedScenes(
                objects, [3], K_TINY, WIDTH, HEIGHT, Backgrounds(WIDTH, HEIGHT), source_poses=[[(1, R0, t0)]]
            )

    def test_bad_targets(self, tiny_root):
        objects = _tiny_objects(tiny_root)
        bg = Backgrounds(WIDTH, HEIGHT)
        with pytest.raises(ValueError, match="targets: obj_ids \\[7\\]"):
            RenderedScenes(objects, [7], K_TINY, WIDTH, HEIGHT, bg)
        with pytest.raises(ValueError, match="targets: expected at least one"):
            RenderedScenes(objects, [], K_TINY, WIDTH, HEIGHT, bg)
        with pytest.raises(ValueError, match="backgrounds: expected size 160x120"):
            RenderedScenes(objects, [1], K_TINY, WIDTH, HEIGHT, Backgrounds(10, 10))


# ---------------------------------------------------------------------------------------------
# Writing, determinism, resume
# ---------------------------------------------------------------------------------------------


class TestSynthesize:
    def test_layout_and_consistency(self, tiny_root, tmp_path):
        split = _synth(tiny_root, tmp_path, 4, workers=1, image_ext=".png")
        assert split == tmp_path / "tiny" / "train_synth"
        assert (tmp_path / "tiny" / "camera.json").read_bytes() == (tiny_root / "tiny" / "camera.json").read_bytes()
        assert (tmp_path / "tiny" / "models" / "models_info.json").is_file()
        ds = BopDataset(tmp_path, "tiny", "train_synth")
        assert len(ds.image_keys) == 4 and ds.models_info is not None
        assert {i.obj_id for i in ds} <= {1, 2, 3} and sum(i.obj_id == 1 for i in ds) == 4
        for inst in ds:
            np.testing.assert_allclose(inst.K, K_TINY)
            assert inst.image.shape == (HEIGHT, WIDTH, 3)
            m, mv = inst.mask, inst.mask_visib
            assert not (mv & ~m).any()
            assert inst.px_count_visib == mv.sum() and inst.px_count_all >= m.sum()
            if inst.px_count_all:
                assert inst.visib_fract == pytest.approx(mv.sum() / inst.px_count_all)
            if mv.any():
                ys, xs = np.nonzero(mv)
                assert list(inst.bbox_visib) == [xs.min(), ys.min(), xs.max() - xs.min(), ys.max() - ys.min()]
                x, y, w, h = inst.bbox_obj
                assert x <= xs.min() and y <= ys.min() and x + w >= xs.max() and y + h >= ys.max()

    def test_deterministic_and_independent_of_workers(self, tiny_root, tmp_path):
        torch.ones(256, 256) @ torch.ones(256, 256)  # the parent has used torch's thread pool before forking
        a = _files(_synth(tiny_root, tmp_path / "a", 5, workers=1, seed=4))
        b = _files(_synth(tiny_root, tmp_path / "b", 5, workers=2, seed=4))
        c = _files(_synth(tiny_root, tmp_path / "c", 5, workers=1, seed=5))
        assert len(a) > 5 and a == b
        assert a.keys() == c.keys() and a != c

    def test_resume_keeps_finished_images(self, tiny_root, tmp_path):
        full = _files(_synth(tiny_root, tmp_path / "full", 6, workers=1))
        split = _synth(tiny_root, tmp_path / "part", 3, workers=1)
        first = {p: os.stat(split / p).st_mtime_ns for p in _files(split)}
        os.utime(split / "000000" / "rgb" / "000000.jpg", ns=(1, 1))  # an old mtime, to see a rewrite
        first["000000/rgb/000000.jpg"] = 1
        _synth(tiny_root, tmp_path / "part", 6, workers=2)
        after = _files(split)
        assert after == full
        for p, t in first.items():
            if not p.endswith(".json"):
                assert os.stat(split / p).st_mtime_ns == t, p

    def test_half_written_image_is_redone(self, tiny_root, tmp_path):
        full = _files(_synth(tiny_root, tmp_path / "full", 3, workers=1))
        split = _synth(tiny_root, tmp_path / "x", 3, workers=1)
        (split / "000000" / "shards" / "000001.json").unlink()  # interrupted before the record ...
        (split / "000000" / "rgb" / "000001.jpg").write_bytes(b"truncated")  # ... with a broken image
        (split / "000000" / "shards" / "000002.json").write_text('{"scene_id": 0')  # a torn record
        _synth(tiny_root, tmp_path / "x", 3, workers=1)
        assert _files(split) == full

    def test_other_settings_refuse_to_resume(self, tiny_root, tmp_path):
        _synth(tiny_root, tmp_path, 1, workers=1)
        with pytest.raises(ValueError, match="already holds images made with other settings \\(seed differ"):
            _synth(tiny_root, tmp_path, 2, workers=1, seed=9)

    def test_poses_from_a_split(self, tiny_root, tmp_path):
        _synth(tiny_root, tmp_path, 3, workers=1)
        src = BopDataset(tmp_path, "tiny", "train_synth", obj_ids=[1])
        split = synthesize(
            tmp_path,
            "tiny",
            [1],
            tmp_path,
            4,
            split="posed",
            source_split="train_synth",
            occlusion=Occlusion(objects=(0, 0), shapes=(0, 0)),
            progress=False,
            workers=1,
        )
        out = BopDataset(tmp_path, "tiny", split.name)
        poses = {(tuple(i.R.ravel().round(6)), tuple(i.t.round(4))) for i in src}
        assert len(out) == 4
        assert all((tuple(i.R.ravel().round(6)), tuple(i.t.round(4))) in poses for i in out)

    def test_bad_arguments(self, tiny_root, tmp_path):
        with pytest.raises(ValueError, match="obj_ids: expected objects of tiny"):
            synthesize(tiny_root, "tiny", [9], tmp_path, 1, progress=False)
        with pytest.raises(ValueError, match="mode: expected 'render' or 'paste'"):
            synthesize(tiny_root, "tiny", [1], tmp_path, 1, mode="draw", progress=False)
        with pytest.raises(ValueError, match="source_split: the paste mode needs"):
            synthesize(tiny_root, "tiny", [1], tmp_path, 1, mode="paste", progress=False)
        with pytest.raises(ValueError, match="occluder_ids"):
            synthesize(tiny_root, "tiny", [1], tmp_path, 1, occluder_ids=[1], progress=False)
        with pytest.raises(ValueError, match="num_images"):
            synthesize(tiny_root, "tiny", [1], tmp_path, -1, progress=False)


# ---------------------------------------------------------------------------------------------
# Cut and paste
# ---------------------------------------------------------------------------------------------


class TestPaste:
    @pytest.fixture(scope="class")
    @classmethod
    def source(cls, tiny_root, tmp_path_factory):
        out = tmp_path_factory.mktemp("paste_src")
        _synth(tiny_root, out, 4, workers=1, image_ext=".png", occlusion=Occlusion(objects=(1, 1), shapes=(0, 0)))
        return out

    def test_in_place_keeps_pose_and_pixels(self, tiny_root, source):
        ds = BopDataset(source, "tiny", "train_synth")
        gen = PastedScenes(
            ds,
            _tiny_objects(tiny_root),
            [1],
            Backgrounds(WIDTH, HEIGHT),
            occlusion=Occlusion(objects=(0, 0), shapes=(0, 0)),
            min_visib=0.0,
            seed=2,
        )
        for index in range(4):
            img = gen(index)
            (inst,) = img.instances
            src = [i for i in ds if i.obj_id == 1 and np.array_equal(i.R, inst.R)]
            assert len(src) == 1
            src = src[0]
            np.testing.assert_array_equal(inst.t, src.t)
            inner = cv2.erode(src.mask_visib.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0  # off the soft edge
            np.testing.assert_array_equal(img.rgb[inner], src.image[inner])
            np.testing.assert_array_equal(inst.mask_visib, src.mask_visib & inst.mask)
            assert abs(int(inst.mask.sum()) - int(src.mask.sum())) <= 2

    def test_reposition_moves_the_pose_consistently(self, tiny_root, source):
        ds = BopDataset(source, "tiny", "train_synth")
        objects = _tiny_objects(tiny_root)
        gen = PastedScenes(
            ds,
            objects,
            [1],
            Backgrounds(WIDTH, HEIGHT),
            reposition=True,
            inside=1.0,
            occlusion=Occlusion(objects=(0, 0), shapes=(0, 0)),
            min_visib=0.0,
            seed=5,
        )
        moved = 0
        for index in range(4):
            (inst,) = gen(index).instances
            np.testing.assert_allclose(inst.R @ inst.R.T, np.eye(3), atol=1e-9)
            src = min((i for i in ds if i.obj_id == 1), key=lambda i: abs(np.linalg.norm(i.t) - np.linalg.norm(inst.t)))
            assert np.linalg.norm(inst.t) == pytest.approx(np.linalg.norm(src.t))
            moved += np.linalg.norm(inst.t - src.t) > 5
            # the warped real mask agrees with the model rendered in the new pose
            if inst.mask.sum() > 30 and src.visib_fract > 0.95:
                iou = (inst.mask_visib & inst.mask).sum() / (inst.mask_visib | inst.mask).sum()
                assert iou > 0.85
        assert moved >= 2

    def test_through_synthesize(self, tiny_root, source, tmp_path):
        split = synthesize(
            source,
            "tiny",
            [1],
            tmp_path,
            3,
            mode="paste",
            source_split="train_synth",
            source_images=[(0, 0), (0, 1)],
            occlusion=Occlusion(objects=(0, 0), shapes=(0, 1)),
            progress=False,
            workers=1,
        )
        out = BopDataset(tmp_path, "tiny", split.name)
        assert len(out.image_keys) == 3 and all(i.obj_id == 1 for i in out)
        config = load_json(split / "synth_config.json")
        assert config["mode"] == "paste" and config["source_images"] == [[0, 0], [0, 1]]

    def test_no_masks(self, shared_data, tiny_root):
        ds = BopDataset(shared_data, "lmo", "test")
        with pytest.raises(ValueError, match="no image of .* holds an instance of \\[1\\] with a mask_visib file"):
            PastedScenes(ds, _tiny_objects(tiny_root), [1], Backgrounds(640, 480))


@pytest.mark.slow
def test_lmo_with_photographs_and_occluders(shared_data, tmp_path):
    split = synthesize(
        shared_data,
        "lmo",
        [1],
        tmp_path,
        2,
        backgrounds=shared_data / "backgrounds",
        occluder_ids=[5, 9],
        occlusion=Occlusion(objects=(1, 2), shapes=(1, 1)),
        workers=2,
        progress=False,
    )
    ds = BopDataset(tmp_path, "lmo", "train_synth")
    assert len(ds.image_keys) == 2 and (tmp_path / "lmo" / "models" / "obj_000012.ply").is_file()
    for inst in ds:
        assert inst.image.shape == (480, 640, 3) and not (inst.mask_visib & ~inst.mask).any()
    assert json.loads((split / "synth_config.json").read_text())["occluder_ids"] == [5, 9]
