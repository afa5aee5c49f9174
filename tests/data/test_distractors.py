import json

import numpy as np
import pytest
import trimesh

from pymeshpose.data.bop import save_camera, save_models_info
from pymeshpose.data.distractors import KINDS, Distractors, distractor_mesh
from pymeshpose.data.objects import ObjectModel
from pymeshpose.data.synth import Backgrounds, Lighting, Occlusion, PoseRanges, RenderedScenes, synthesize

WIDTH, HEIGHT = 160, 120
K = np.array([[200.0, 0.0, 79.5], [0.0, 200.0, 59.5], [0.0, 0.0, 1.0]])
POSES = PoseRanges(distance=(300.0, 450.0), inside=1.0)
BARE = Occlusion(objects=(0, 0), shapes=(0, 0))


def _box_object():
    m = trimesh.creation.box((60.0, 40.0, 30.0)).subdivide().subdivide()
    v = np.asarray(m.vertices)
    colors = (np.clip((v - v.min(0)) / np.ptp(v, axis=0), 0, 1) * 200 + 40).astype(np.uint8)
    return ObjectModel(v, np.asarray(m.faces), colors=colors, obj_id=1)


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("bop")
    d = root / "tiny"
    save_camera(d / "camera.json", {"K": K, "width": WIDTH, "height": HEIGHT, "depth_scale": 1.0})
    (d / "models").mkdir(parents=True)
    m = _box_object()
    m.to_trimesh().export(d / "models" / "obj_000001.ply")
    save_models_info(d / "models" / "models_info.json", {1: m.model_info()})
    return root


class TestDistractorMesh:
    @pytest.mark.parametrize("kind", KINDS)
    def test_size_subdivision_and_colours(self, kind):
        m = distractor_mesh(np.random.default_rng(0), 120.0, kind=kind, max_edges=10)
        assert m.kind == kind and m.obj_id == 0
        assert m.vertices.dtype == np.float32 and m.faces.dtype == np.int64 and m.colors.dtype == np.uint8
        assert m.colors.shape == m.vertices.shape
        # the bounding sphere about the origin has the requested diameter
        assert 2 * np.linalg.norm(m.vertices, axis=1).max() == pytest.approx(120.0, rel=1e-5)
        edges = m.vertices[m.faces[:, [1, 2, 0]]] - m.vertices[m.faces]
        assert np.linalg.norm(edges, axis=-1).max() <= 12.0 + 1e-3
        assert m.faces.min() >= 0 and m.faces.max() < len(m.vertices)
        if kind == "box":
            assert m.normals is None  # flat shading
        else:
            np.testing.assert_allclose(np.linalg.norm(m.normals, axis=1), 1.0, atol=1e-5)

    def test_seeded(self):
        a = distractor_mesh(np.random.default_rng(5), 80.0)
        b = distractor_mesh(np.random.default_rng(5), 80.0)
        assert a.kind == b.kind
        np.testing.assert_array_equal(a.vertices, b.vertices)
        np.testing.assert_array_equal(a.colors, b.colors)

    def test_texture_colours_come_from_the_texture(self):
        texture = np.zeros((8, 8, 3), np.uint8)
        texture[:, :4] = (255, 0, 0)
        texture[:, 4:] = (0, 0, 255)
        m = distractor_mesh(np.random.default_rng(1), 100.0, texture=texture, kind="ellipsoid")
        seen = {tuple(c) for c in m.colors.tolist()}
        assert seen == {(255, 0, 0), (0, 0, 255)}  # both halves of the texture, nothing else

    def test_plain_colour_is_one_colour_with_small_noise(self):
        m = distractor_mesh(np.random.default_rng(2), 100.0, kind="cylinder")
        spread = m.colors.astype(int).max(0) - m.colors.astype(int).min(0)
        assert (spread <= 24).all()

    def test_bad_arguments(self):
        rng = np.random.default_rng(0)
        with pytest.raises(ValueError, match="diameter"):
            distractor_mesh(rng, 0.0)
        with pytest.raises(ValueError, match="diameter"):
            distractor_mesh(rng, float("nan"))
        with pytest.raises(ValueError, match="texture"):
            distractor_mesh(rng, 10.0, texture=np.zeros((4, 4), np.uint8))
        with pytest.raises(ValueError, match="texture"):
            distractor_mesh(rng, 10.0, texture=np.zeros((4, 4, 3), np.float32))
        with pytest.raises(ValueError, match="kind"):
            distractor_mesh(rng, 10.0, kind="teapot")
        with pytest.raises(ValueError, match="max_edges"):
            distractor_mesh(rng, 10.0, max_edges=0)


class TestDistractorsConfig:
    def test_defaults_add_none(self):
        assert not Distractors().enabled
        assert Distractors(count=(0, 3)).enabled

    @pytest.mark.parametrize(
        "kw, name",
        [
            ({"count": (2, 1)}, "count"),
            ({"count": (-1, 2)}, "count"),
            ({"count": (0.5, 2)}, "count"),
            ({"diameter": (0.0, 10.0)}, "diameter"),
            ({"near": 1.5}, "near"),
            ({"distance": (0.0, 1.0)}, "distance"),
            ({"offset": (-0.1, 1.0)}, "offset"),
        ],
    )
    def test_bad_values_name_the_field(self, kw, name):
        with pytest.raises(ValueError, match=name):
            Distractors(**kw)

    def test_not_a_pair(self):
        with pytest.raises(TypeError, match="count: expected a"):
            Distractors(count=3)


def _scenes(objects, distractors, seed=4):
    return RenderedScenes(
        objects,
        [1],
        K,
        WIDTH,
        HEIGHT,
        Backgrounds(WIDTH, HEIGHT),
        poses=POSES,
        occlusion=BARE,
        lighting=Lighting(),
        distractors=distractors,
        seed=seed,
    )


class TestDistractorsInScenes:
    def test_none_leaves_images_unchanged(self, tiny_root):
        objects = {1: ObjectModel.from_bop(tiny_root / "tiny" / "models", 1)}
        plain = RenderedScenes(
            objects, [1], K, WIDTH, HEIGHT, Backgrounds(WIDTH, HEIGHT), poses=POSES, occlusion=BARE, seed=4
        )
        off = _scenes(objects, Distractors())
        for index in range(3):
            np.testing.assert_array_equal(plain(index).rgb, off(index).rgb)

    def test_behind_changes_pixels_not_annotations(self, tiny_root):
        objects = {1: ObjectModel.from_bop(tiny_root / "tiny" / "models", 1)}
        none = _scenes(objects, Distractors())
        behind = _scenes(objects, Distractors(count=(2, 2), near=1.0, distance=(3.0, 3.0), diameter=(300, 400)))
        changed = 0
        for index in range(4):
            a, b = none(index), behind(index)
            assert len(b.instances) == 1  # never annotated
            ia, ib = a.instances[0], b.instances[0]
            np.testing.assert_array_equal(ia.R, ib.R)
            np.testing.assert_array_equal(ia.mask, ib.mask)
            np.testing.assert_array_equal(ia.mask_visib, ib.mask_visib)
            background = ~ia.mask
            changed += (a.rgb[background] != b.rgb[background]).any(-1).mean() > 0.05
        assert changed >= 3

    def test_in_front_hides_the_target(self, tiny_root):
        objects = {1: ObjectModel.from_bop(tiny_root / "tiny" / "models", 1)}
        none = _scenes(objects, Distractors())
        front = _scenes(
            objects, Distractors(count=(1, 1), near=1.0, distance=(0.4, 0.4), offset=(0.0, 0.0), diameter=(150, 150))
        )
        hidden = 0
        for index in range(6):
            ia, ib = none(index).instances[0], front(index).instances[0]
            np.testing.assert_array_equal(ia.mask, ib.mask)
            assert not (ib.mask_visib & ~ia.mask_visib).any()
            assert ib.gt_info["visib_fract"] == pytest.approx(ib.mask_visib.sum() / ib.gt_info["px_count_all"])
            hidden += ib.gt_info["visib_fract"] < 0.5 * ia.gt_info["visib_fract"]
        assert hidden >= 4

    def test_bad_type(self, tiny_root):
        objects = {1: ObjectModel.from_bop(tiny_root / "tiny" / "models", 1)}
        with pytest.raises(TypeError, match="distractors"):
            _scenes(objects, (1, 2))


class TestSynthesize:
    def test_config_records_distractors_only_when_used(self, tiny_root, tmp_path):
        kw = {"poses": POSES, "occlusion": BARE, "progress": False, "workers": 1}
        plain = synthesize(tiny_root, "tiny", [1], tmp_path / "a", 2, **kw)
        used = synthesize(tiny_root, "tiny", [1], tmp_path / "b", 2, distractors=Distractors(count=(1, 3)), **kw)
        assert "distractors" not in json.loads((plain / "synth_config.json").read_text())
        assert json.loads((used / "synth_config.json").read_text())["distractors"]["count"] == [1, 3]
        with pytest.raises(ValueError, match="synth_config|distractors"):
            synthesize(tiny_root, "tiny", [1], tmp_path / "b", 3, distractors=Distractors(count=(2, 3)), **kw)

    def test_paste_mode_refuses_distractors(self, tiny_root, tmp_path):
        with pytest.raises(ValueError, match="distractors"):
            synthesize(
                tiny_root,
                "tiny",
                [1],
                tmp_path,
                1,
                mode="paste",
                source_split="train",
                distractors=Distractors(count=(1, 1)),
                progress=False,
            )
