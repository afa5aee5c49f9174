import math

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.distance import pdist
from scipy.spatial.transform import Rotation

from pymeshpose.data.bop import load_models_info, save_models_info
from pymeshpose.data.objects import ObjectModel, compute_diameter, symmetry_transforms

LMO_IDS = (1, 5, 6, 8, 9, 10, 11, 12)


@pytest.fixture(scope="module")
def lmo_models(shared_data):
    return {i: ObjectModel.from_bop(shared_data / "lmo" / "models", i) for i in LMO_IDS}


@pytest.fixture(scope="module")
def lmo_info(shared_data):
    return load_models_info(shared_data / "lmo" / "models" / "models_info.json")


def _tetra():
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return v, f


class TestLmoModels:
    def test_all_load_with_attributes(self, lmo_models):
        for i, m in lmo_models.items():
            assert m.obj_id == i
            assert m.vertices.dtype == np.float64 and m.vertices.shape[1] == 3
            assert m.faces.dtype == np.int64 and m.faces.shape[1] == 3
            assert m.colors is not None and m.colors.dtype == np.uint8 and m.colors.shape == m.vertices.shape
            np.testing.assert_allclose(np.linalg.norm(m.normals, axis=1), 1.0, atol=1e-4)
            assert m.faces.max() == m.num_vertices - 1

    def test_diameter_and_bbox_match_models_info(self, lmo_models, lmo_info):
        for i, m in lmo_models.items():
            info = lmo_info[i]
            assert m.diameter == info["diameter"]
            # models_info stores 6 significant digits
            assert compute_diameter(m.vertices) == pytest.approx(info["diameter"], abs=1e-3)
            np.testing.assert_allclose(m.bbox_min, [info[f"min_{a}"] for a in "xyz"], atol=1e-3)
            np.testing.assert_allclose(m.bbox_size, [info[f"size_{a}"] for a in "xyz"], atol=1e-3)

    def test_ply_matches_file_content(self, shared_data, lmo_models):
        # Independent read of the PLY (trimesh's own parser, as stored) for the first vertex of object 1.
        mesh = trimesh.load(shared_data / "lmo" / "models" / "obj_000001.ply", process=False)
        m = lmo_models[1]
        np.testing.assert_array_equal(m.vertices, mesh.vertices)
        np.testing.assert_array_equal(m.faces, mesh.faces)
        np.testing.assert_array_equal(m.colors, mesh.visual.vertex_colors[:, :3])
        np.testing.assert_allclose(m.normals[0], [-0.617876, 0.77406, -0.138061], atol=1e-6)

    def test_object_12_is_repaired(self, lmo_models):
        # obj_000012.ply really has 2 duplicated vertices and 4 zero-area faces.
        assert lmo_models[12].repairs == {"merged_vertices": 2, "degenerate_faces": 4, "unreferenced_vertices": 0}
        assert lmo_models[1].repairs == {"merged_vertices": 0, "degenerate_faces": 0, "unreferenced_vertices": 0}

    def test_eggbox_and_glue_symmetries_map_the_model_onto_itself(self, lmo_models):
        for i in (10, 11):
            m = lmo_models[i]
            assert m.is_symmetric
            S = m.symmetries
            assert S.shape == (2, 4, 4)
            np.testing.assert_array_equal(S[0], np.eye(4))
            R, t = S[1, :3, :3], S[1, :3, 3]
            np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
            tree = cKDTree(m.vertices)
            d_sym, _ = tree.query(m.vertices @ R.T + t)
            # a rotation that is not a symmetry, for contrast: 90 degrees about the symmetry axis
            axis = Rotation.from_matrix(R).as_rotvec()
            R90 = Rotation.from_rotvec(axis / np.linalg.norm(axis) * math.pi / 2).as_matrix()
            d_not, _ = tree.query(m.vertices @ R90.T)
            assert d_sym.mean() < 0.015 * m.diameter
            assert d_not.mean() > 2 * d_sym.mean()

    def test_others_are_not_symmetric(self, lmo_models):
        for i in (1, 5, 6, 8, 9, 12):
            assert not lmo_models[i].is_symmetric
            np.testing.assert_array_equal(lmo_models[i].symmetries, np.eye(4)[None])

    def test_model_info_round_trip(self, lmo_models, lmo_info, tmp_path):
        infos = {i: m.model_info() for i, m in lmo_models.items()}
        for i, info in infos.items():
            for k in ("min_x", "size_z", "diameter"):
                assert info[k] == pytest.approx(lmo_info[i][k], abs=1e-3)
        np.testing.assert_allclose(infos[10]["symmetries_discrete"], lmo_info[10]["symmetries_discrete"])
        save_models_info(tmp_path / "models_info.json", infos)
        back = load_models_info(tmp_path / "models_info.json")
        assert back.keys() == infos.keys()
        for i in infos:
            for k, v in infos[i].items():
                np.testing.assert_array_equal(back[i][k], v)

    def test_arrays_are_read_only(self, lmo_models):
        with pytest.raises(ValueError, match="read-only"):
            lmo_models[1].vertices[0, 0] = 1.0

    def test_content_hash(self, lmo_models):
        m = lmo_models[1]
        v = m.vertices.copy()
        v[0, 0] += 1e-9
        assert m.content_hash() == ObjectModel(m.vertices, m.faces).content_hash()
        assert m.content_hash() != ObjectModel(v, m.faces).content_hash()

    def test_to_trimesh(self, lmo_models):
        t = lmo_models[9].to_trimesh()
        np.testing.assert_array_equal(t.vertices, lmo_models[9].vertices)
        np.testing.assert_array_equal(t.visual.vertex_colors[:, :3], lmo_models[9].colors)


class TestDiameter:
    @pytest.mark.parametrize("n", [2, 3, 10, 257, 3000])
    def test_matches_brute_force(self, n):
        rng = np.random.default_rng(n)
        X = rng.normal(size=(n, 3)) * [1.0, 4.0, 2.0] + 50.0
        assert compute_diameter(X) == pytest.approx(pdist(X).max(), rel=1e-14)

    def test_near_ties_on_a_sphere(self):
        rng = np.random.default_rng(0)
        X = rng.normal(size=(2000, 3))
        X /= np.linalg.norm(X, axis=1, keepdims=True)
        assert compute_diameter(X) == pytest.approx(pdist(X).max(), rel=1e-14)

    def test_degenerate(self):
        assert compute_diameter(np.zeros((0, 3))) == 0.0
        assert compute_diameter(np.ones((1, 3))) == 0.0
        assert compute_diameter(np.ones((5, 3))) == 0.0
        assert compute_diameter(np.array([[0.0, 0, 0], [0, 0, 0], [3, 4, 0]])) == 5.0
        line = np.linspace(0, 1, 50)[:, None] * [[1.0, 2.0, 2.0]]
        assert compute_diameter(line) == pytest.approx(3.0)

    def test_bad_input(self):
        with pytest.raises(ValueError, match=r"points: expected shape \(N, 3\)"):
            compute_diameter(np.zeros((4, 2)))
        with pytest.raises(ValueError, match="NaN or inf"):
            compute_diameter(np.array([[0.0, 0, np.nan], [1, 1, 1]]))


class TestSymmetryTransforms:
    def test_no_symmetry_is_identity(self):
        np.testing.assert_array_equal(symmetry_transforms(), np.eye(4)[None])

    def test_continuous_matches_bop_discretisation(self):
        # BOP: n = ceil(pi / step) rotations by 2 pi i / n about the axis through the offset.
        axis, offset = np.array([0.0, 0.0, 2.0]), np.array([1.0, -2.0, 3.0])
        S = symmetry_transforms(None, [{"axis": axis, "offset": offset}], 0.01)
        n = math.ceil(math.pi / 0.01)
        assert n == 315 and S.shape == (n, 4, 4)
        for i in (0, 1, 100, n - 1):
            R = Rotation.from_rotvec([0.0, 0.0, 2 * math.pi * i / n]).as_matrix()
            np.testing.assert_allclose(S[i, :3, :3], R, atol=1e-14)
            np.testing.assert_allclose(S[i, :3, 3], offset - R @ offset, atol=1e-12)
        # points on the axis are fixed; a point at distance d/2 moves at most step * d per step
        p = offset + 5.0 * axis
        np.testing.assert_allclose(S[:, :3, :3] @ p + S[:, :3, 3], np.broadcast_to(p, (n, 3)), atol=1e-12)
        d = 10.0
        q = offset + np.array([d / 2, 0.0, 0.0])
        moved = S[:, :3, :3] @ q + S[:, :3, 3]
        assert np.linalg.norm(moved[1] - moved[0]) <= 0.01 * d

    def test_discrete_and_continuous_combined(self):
        flip = np.diag([1.0, -1.0, -1.0, 1.0])
        flip[:3, 3] = [0.0, 0.0, 4.0]
        S = symmetry_transforms(flip[None], [{"axis": [0, 0, 1], "offset": [0, 0, 0]}], 0.5)
        n = math.ceil(math.pi / 0.5)
        assert S.shape == (2 * n, 4, 4)
        np.testing.assert_array_equal(S[0], np.eye(4))
        C = Rotation.from_rotvec([0.0, 0.0, 2 * math.pi / n]).as_matrix()
        np.testing.assert_allclose(S[n + 1, :3, :3], C @ flip[:3, :3], atol=1e-14)
        np.testing.assert_allclose(S[n + 1, :3, 3], C @ flip[:3, 3], atol=1e-12)
        np.testing.assert_allclose(S[:, 3], np.broadcast_to([0, 0, 0, 1.0], (2 * n, 4)))

    def test_discrete_rotations_projected_on_so3(self):
        near = np.eye(4)
        near[:3, :3] = np.diag([-1.0, -1.0, 1.0]) + 1e-5
        S = symmetry_transforms(near[None])
        np.testing.assert_allclose(S[1, :3, :3].T @ S[1, :3, :3], np.eye(3), atol=1e-13)
        np.testing.assert_allclose(S[1, :3, :3], near[:3, :3], atol=1e-4)

    def test_model_uses_step(self):
        m = ObjectModel(*_tetra(), symmetries_continuous=[{"axis": [0, 0, 1], "offset": [0, 0, 0]}])
        assert m.is_symmetric
        assert len(m.symmetries) == 315
        assert len(m.symmetry_transforms(0.1)) == 32

    def test_bad_input(self):
        with pytest.raises(ValueError, match="max_sym_disc_step"):
            symmetry_transforms(None, None, 0.0)
        with pytest.raises(ValueError, match="non-zero axis"):
            symmetry_transforms(None, [{"axis": [0, 0, 0], "offset": [0, 0, 0]}])


class TestConstruction:
    def test_from_arrays(self):
        v, f = _tetra()
        m = ObjectModel(v * 10, f, obj_id=3)
        assert m.obj_id == 3 and m.num_vertices == 4 and m.num_faces == 4
        assert m.diameter == pytest.approx(10 * math.sqrt(2))
        assert m.colors is None
        # outward area-weighted normal of the corner (1, 0, 0): faces [0,1,3] (-y), [0,2,1] (-z), [1,2,3]
        n = (
            np.array([0.0, -1.0, 0.0]) * 0.5
            + np.array([0.0, 0.0, -1.0]) * 0.5
            + np.ones(3) / math.sqrt(3) * math.sqrt(3) / 2
        )
        np.testing.assert_allclose(m.normals[1], n / np.linalg.norm(n), atol=1e-12)

    @pytest.mark.parametrize("units,scale", [("mm", 1.0), ("cm", 10.0), ("m", 1000.0)])
    def test_from_file_units(self, tmp_path, units, scale):
        box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
        path = tmp_path / "box.stl"
        box.export(path)
        m = ObjectModel.from_file(path, obj_id=7, units=units)
        np.testing.assert_allclose(m.bbox_size, np.array([1.0, 2.0, 3.0]) * scale)
        assert m.diameter == pytest.approx(math.sqrt(14.0) * scale)
        assert m.obj_id == 7

    def test_from_file_obj_with_colors(self, tmp_path):
        box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
        box.visual.vertex_colors = np.tile([10, 20, 30, 255], (len(box.vertices), 1)).astype(np.uint8)
        path = tmp_path / "box.ply"
        box.export(path)
        m = ObjectModel.from_file(path)
        np.testing.assert_array_equal(m.colors, np.tile([10, 20, 30], (8, 1)))

    def test_repairs(self):
        v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 0], [5, 5, 5], [2, 0, 0]])
        f = np.array([[0, 2, 1], [0, 4, 3], [0, 3, 2], [1, 2, 3], [0, 1, 6]])  # 4 duplicates 1; face 4 collinear
        colors = np.arange(21, dtype=np.uint8).reshape(7, 3)
        m = ObjectModel(v, f, colors=colors)
        assert m.repairs == {"merged_vertices": 1, "degenerate_faces": 1, "unreferenced_vertices": 2}
        np.testing.assert_array_equal(m.vertices, v[:4])
        np.testing.assert_array_equal(m.faces, _tetra()[1][[0, 1, 2, 3]])
        np.testing.assert_array_equal(m.colors, colors[:4])

    @pytest.mark.parametrize(
        "v,f,match",
        [
            (
                np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0]]),
                np.array([[0, 1, 2], [0, 3, 2]]),
                "1 duplicate vertices",
            ),
            (
                np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0]]),
                np.array([[0, 1, 2], [0, 1, 3]]),
                "1 degenerate faces",
            ),
            (
                np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 2, 2]]),
                np.array([[0, 1, 2]]),
                "1 vertices are used by no face",
            ),
        ],
    )
    def test_repair_false_raises(self, v, f, match):
        with pytest.raises(ValueError, match=f"array: {match}"):
            ObjectModel(v, f, repair=False)

    def test_bad_meshes_raise_naming_the_problem(self):
        v, f = _tetra()
        bad = v.copy()
        bad[2, 1] = np.nan
        with pytest.raises(ValueError, match=r"1 of 4 vertices have NaN or inf coordinates \(first: vertex 2\)"):
            ObjectModel(bad, f)
        with pytest.raises(ValueError, match="no faces"):
            ObjectModel(v, np.zeros((0, 3), np.int64))
        with pytest.raises(ValueError, match=r"faces: expected vertex indices in \[0, 4\), got \[0, 4\]"):
            ObjectModel(v, f + (f == 3))
        with pytest.raises(ValueError, match=r"faces: expected shape \(F, 3\)"):
            ObjectModel(v, np.array([[0, 1, 2, 3]]))
        with pytest.raises(TypeError, match="faces: expected an integer dtype"):
            ObjectModel(v, f.astype(np.float64))
        with pytest.raises(ValueError, match=r"vertices: expected shape \(V, 3\)"):
            ObjectModel(v[:, :2], f)
        with pytest.raises(ValueError, match="colors: expected shape"):
            ObjectModel(v, f, colors=np.zeros((3, 3), np.uint8))
        with pytest.raises(ValueError, match=r"symmetries_continuous\[0\]: expected a finite non-zero axis"):
            ObjectModel(v, f, symmetries_continuous=[{"axis": [0, 0, 0], "offset": [0, 0, 0]}])
        with pytest.raises(ValueError, match=r"symmetries_discrete: expected shape \(S, 4, 4\)"):
            ObjectModel(v, f, symmetries_discrete=np.eye(3))
        with pytest.raises(ValueError, match="every face is degenerate"):
            ObjectModel(np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]), np.array([[0, 1, 2]]))

    def test_bad_files_raise_naming_the_file(self, tmp_path):
        with pytest.raises(FileNotFoundError, match="nothing.ply: file not found"):
            ObjectModel.from_file(tmp_path / "nothing.ply")
        garbage = tmp_path / "garbage.ply"
        garbage.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nend_header\n1 2\n")
        with pytest.raises(ValueError, match="garbage.ply"):
            ObjectModel.from_file(garbage)
        cloud = tmp_path / "cloud.ply"
        trimesh.PointCloud(np.random.default_rng(0).normal(size=(10, 3))).export(cloud)
        with pytest.raises(ValueError, match=r"cloud.ply: the mesh has no faces"):
            ObjectModel.from_file(cloud)
        nan = tmp_path / "nan.obj"
        nan.write_text("v 0 0 0\nv 1 0 0\nv 0 nan 0\nf 1 2 3\n")
        with pytest.raises(ValueError, match="nan.obj"):
            ObjectModel.from_file(nan)
        with pytest.raises(ValueError, match="units"):
            ObjectModel.from_file(nan, units="inch")

    def test_mesh_hierarchy(self, tmp_path):
        sphere = trimesh.creation.icosphere(subdivisions=3, radius=50.0)
        h = ObjectModel(sphere.vertices, sphere.faces).mesh_hierarchy(
            num_vertices=200, num_levels=2, cache_dir=tmp_path
        )
        assert abs(h.num_vertices[0] - 200) <= 10 and abs(h.num_vertices[1] - 50) <= 3
        assert (tmp_path / "hierarchy" / f"{h.key}.npz").is_file()

    def test_from_bop_without_models_info(self, shared_data, tmp_path):
        src = shared_data / "lmo" / "models" / "obj_000011.ply"
        (tmp_path / "obj_000011.ply").write_bytes(src.read_bytes())
        m = ObjectModel.from_bop(tmp_path, 11)
        assert not m.is_symmetric
        assert m.diameter == pytest.approx(175.889, abs=1e-3)
