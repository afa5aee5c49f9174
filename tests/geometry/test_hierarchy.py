import numpy as np
import pytest
import torch
import trimesh

from pymeshpose.data.objects import ObjectModel
from pymeshpose.geometry import hierarchy as hmod
from pymeshpose.geometry.hierarchy import (
    MeshHierarchy,
    build_mesh_hierarchy,
    clean_mesh,
    closest_points_on_mesh,
    decimate,
    mesh_hash,
)
from pymeshpose.graph import scaled_laplacian


@pytest.fixture(scope="module")
def models(shared_data):
    return {i: ObjectModel.from_bop(shared_data / "lmo" / "models", i) for i in (1, 11)}


@pytest.fixture(scope="module")
def hierarchies(models, tmp_path_factory):
    cache = tmp_path_factory.mktemp("hierarchy_cache")
    return {i: build_mesh_hierarchy(m.vertices, m.faces, cache_dir=cache) for i, m in models.items()}


def _dense(x):
    return x.to_dense().numpy()


def _surface_centroid(v, f):
    tri = v[f]
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    return (area[:, None] * tri.mean(axis=1)).sum(axis=0) / area.sum()


class TestLmoHierarchy:
    def test_vertex_counts(self, hierarchies):
        for h in hierarchies.values():
            assert h.num_levels == 3
            for n, target in zip(h.num_vertices, (1000, 250, 63)):
                assert abs(n - target) <= 0.05 * target
            assert [f.shape[0] for f in h.faces] == [len(f) for f in h.faces]
            for v, f in zip(h.vertices, h.faces):
                assert v.dtype == torch.float64 and f.dtype == torch.int64
                assert int(f.max()) == len(v) - 1 and int(f.min()) == 0

    def test_upsampling_rows_are_barycentric(self, hierarchies):
        for h in hierarchies.values():
            for l, U in enumerate(h.upsample):
                assert U.layout == torch.sparse_csr and U.shape == (h.num_vertices[l], h.num_vertices[l + 1])
                np.testing.assert_array_equal(U.crow_indices().numpy(), np.arange(0, 3 * U.shape[0] + 1, 3))
                w = U.values().numpy()
                assert (w >= 0).all()
                np.testing.assert_allclose(_dense(U).sum(axis=1), 1.0, atol=1e-12)
                cols = U.col_indices().numpy().reshape(-1, 3)
                assert (np.diff(cols, axis=1) > 0).all()  # sorted, distinct: the corners of one face

    def test_upsampling_reproduces_fine_vertices(self, hierarchies, models):
        for i, h in hierarchies.items():
            d = models[i].diameter
            for l, U in enumerate(h.upsample):
                err = (U @ h.vertices[l + 1] - h.vertices[l]).norm(dim=1).numpy()
                assert err.mean() < 0.01 * d and err.max() < 0.05 * d

    def test_upsampling_is_the_closest_point_projection(self, hierarchies):
        # independent reference: trimesh's closest point (rtree + its own point-triangle routine)
        h = hierarchies[1]
        coarse = trimesh.Trimesh(h.vertices[1].numpy(), h.faces[1].numpy(), process=False)
        ref, dist, _ = trimesh.proximity.closest_point(coarse, h.vertices[0].numpy())
        ours = (h.upsample[0] @ h.vertices[1]).numpy()
        np.testing.assert_allclose(np.linalg.norm(ours - h.vertices[0].numpy(), axis=1), dist, atol=1e-9)

    def test_downsampling_picks_nearest_fine_vertex(self, hierarchies):
        for h in hierarchies.values():
            for l, D in enumerate(h.downsample):
                assert D.shape == (h.num_vertices[l + 1], h.num_vertices[l])
                np.testing.assert_array_equal(D.crow_indices().numpy(), np.arange(D.shape[0] + 1))
                np.testing.assert_array_equal(D.values().numpy(), 1.0)
                fine, coarse = h.vertices[l].numpy(), h.vertices[l + 1].numpy()
                dist = np.linalg.norm(coarse[:, None] - fine[None], axis=2)
                np.testing.assert_allclose(
                    dist[np.arange(len(coarse)), D.col_indices().numpy()], dist.min(axis=1), atol=1e-9
                )

    def test_frame_and_scale_preserved(self, hierarchies, models):
        for i, h in hierarchies.items():
            m = models[i]
            v = h.vertices[0].numpy()
            np.testing.assert_allclose(v.min(axis=0), m.bbox_min, atol=0.01 * m.diameter)
            np.testing.assert_allclose(v.max(axis=0) - v.min(axis=0), m.bbox_size, atol=0.01 * m.diameter)
            np.testing.assert_allclose(
                _surface_centroid(v, h.faces[0].numpy()),
                _surface_centroid(m.vertices, m.faces),
                atol=0.005 * m.diameter,
            )
            full = trimesh.Trimesh(v, h.faces[0].numpy(), process=False)
            _, dist, _ = trimesh.proximity.closest_point(full, m.vertices[::7])
            assert dist.mean() < 0.002 * m.diameter

    def test_laplacians(self, hierarchies):
        h = hierarchies[11]
        for l, L in enumerate(h.laplacians):
            assert L.layout == torch.sparse_csr and L.shape == (h.num_vertices[l],) * 2
            ref = scaled_laplacian(h.faces[l], h.num_vertices[l], dtype=torch.float64)
            np.testing.assert_allclose(_dense(L), _dense(ref), atol=1e-12)

    def test_to(self, hierarchies):
        h = hierarchies[1]
        g = h.to("cpu", dtype=torch.float32)
        assert g.vertices[0].dtype == torch.float32 and g.faces[0].dtype == torch.int64
        assert g.upsample[0].dtype == torch.float32 and g.laplacians[0].dtype == torch.float32
        assert g.downsample[1].dtype == torch.float32
        np.testing.assert_allclose(_dense(g.upsample[1]), _dense(h.upsample[1]), atol=1e-6)
        assert h.vertices[0].dtype == torch.float64  # the original is untouched
        assert g.key == h.key and g.num_vertices == h.num_vertices

    @pytest.mark.gpu
    def test_to_cuda(self, hierarchies):
        g = hierarchies[1].to("cuda", dtype=torch.float32)
        x = torch.randn(g.num_vertices[1], 5, device="cuda")
        assert (g.upsample[0] @ x).shape == (g.num_vertices[0], 5)


class TestCache:
    def _mesh(self):
        m = trimesh.creation.icosphere(subdivisions=4, radius=50.0)
        return np.asarray(m.vertices), np.asarray(m.faces)

    def _count_builds(self, monkeypatch):
        calls = []
        real = hmod.decimate

        def counting(*args, **kwargs):
            calls.append(1)
            return real(*args, **kwargs)

        monkeypatch.setattr(hmod, "decimate", counting)
        return calls

    def test_hit_miss_and_rebuild(self, tmp_path, monkeypatch):
        v, f = self._mesh()
        calls = self._count_builds(monkeypatch)
        kw = dict(num_vertices=400, num_levels=2, cache_dir=tmp_path)
        h1 = build_mesh_hierarchy(v, f, **kw)
        assert len(calls) == 2
        files = list((tmp_path / "hierarchy").glob("*.npz"))
        assert [p.name for p in files] == [f"{h1.key}.npz"]
        h2 = build_mesh_hierarchy(v, f, **kw)
        assert len(calls) == 2  # hit: loaded, not rebuilt
        for a, b in zip(h1.vertices + h1.faces, h2.vertices + h2.faces):
            assert torch.equal(a, b)
        for a, b in zip(h1.upsample + h1.downsample + h1.laplacians, h2.upsample + h2.downsample + h2.laplacians):
            np.testing.assert_array_equal(_dense(a), _dense(b))
        # a changed mesh and a changed setting are misses with their own files
        v2 = v.copy()
        v2[0] *= 1.01
        h3 = build_mesh_hierarchy(v2, f, **kw)
        h4 = build_mesh_hierarchy(v, f, num_vertices=400, num_levels=2, factor=3, cache_dir=tmp_path)
        assert len(calls) == 6
        assert len({h1.key, h3.key, h4.key}) == 3
        assert len(list((tmp_path / "hierarchy").glob("*.npz"))) == 3
        assert not list((tmp_path / "hierarchy").glob(".*"))  # no temporary files left

    @pytest.mark.parametrize("corruption", ["garbage", "truncated", "bad_weights"])
    def test_corrupt_file_is_rebuilt(self, tmp_path, monkeypatch, corruption):
        v, f = self._mesh()
        kw = dict(num_vertices=300, num_levels=2, cache_dir=tmp_path)
        h = build_mesh_hierarchy(v, f, **kw)
        path = tmp_path / "hierarchy" / f"{h.key}.npz"
        if corruption == "garbage":
            path.write_bytes(b"not an npz")
        elif corruption == "truncated":
            path.write_bytes(path.read_bytes()[:200])
        else:
            arrays = h.to_arrays()
            arrays["up_weights_0"] = arrays["up_weights_0"] * 2
            np.savez(path, **arrays)
        calls = self._count_builds(monkeypatch)
        with pytest.warns(RuntimeWarning, match="rebuilding the mesh hierarchy"):
            h2 = build_mesh_hierarchy(v, f, **kw)
        assert len(calls) == 2
        assert torch.equal(h2.vertices[0], h.vertices[0])
        MeshHierarchy.load(path)  # replaced by a valid file

    def test_no_cache(self, tmp_path):
        v, f = self._mesh()
        build_mesh_hierarchy(v, f, num_vertices=300, num_levels=2, cache_dir=tmp_path, use_cache=False)
        assert not (tmp_path / "hierarchy").exists()

    def test_save_load_round_trip(self, tmp_path):
        v, f = self._mesh()
        h = build_mesh_hierarchy(v, f, num_vertices=600, num_levels=3, factor=2, use_cache=False)
        h.save(tmp_path / "h.npz")
        g = MeshHierarchy.load(tmp_path / "h.npz")
        assert g.key == h.key and g.settings == h.settings == {"num_vertices": 600, "num_levels": 3, "factor": 2}
        for a, b in zip(h.upsample + h.downsample, g.upsample + g.downsample):
            np.testing.assert_array_equal(_dense(a), _dense(b))
        with pytest.raises(FileNotFoundError, match="none.npz: file not found"):
            MeshHierarchy.load(tmp_path / "none.npz")
        (tmp_path / "bad.npz").write_bytes(b"x")
        with pytest.raises(ValueError, match="bad.npz: not a readable mesh hierarchy file"):
            MeshHierarchy.load(tmp_path / "bad.npz")


class TestSmallAndBadInput:
    def test_mesh_smaller_than_target_is_kept(self):
        m = trimesh.creation.icosphere(subdivisions=3)  # 642 vertices
        h = build_mesh_hierarchy(m.vertices, m.faces, use_cache=False)
        assert h.num_vertices[0] == 642
        np.testing.assert_array_equal(h.vertices[0].numpy(), m.vertices)
        assert abs(h.num_vertices[1] - 250) <= 13

    def test_torch_input(self):
        m = trimesh.creation.icosphere(subdivisions=2)
        h = build_mesh_hierarchy(
            torch.tensor(m.vertices), torch.tensor(m.faces), num_vertices=100, num_levels=2, use_cache=False
        )
        assert abs(h.num_vertices[0] - 100) <= 5

    def test_bad_input(self):
        m = trimesh.creation.icosphere(subdivisions=2)
        v, f = np.asarray(m.vertices), np.asarray(m.faces)
        with pytest.raises(ValueError, match=r"num_levels: level 5 would have 1000 / 4\^5 = 1 < 4 vertices"):
            build_mesh_hierarchy(v, f, num_levels=6, use_cache=False)
        with pytest.raises(ValueError, match="factor: expected an integer >= 2, got 1"):
            build_mesh_hierarchy(v, f, factor=1, use_cache=False)
        with pytest.raises(ValueError, match="num_vertices: expected an integer >= 4"):
            build_mesh_hierarchy(v, f, num_vertices=2.5, use_cache=False)
        bad = v.copy()
        bad[3, 0] = np.inf
        with pytest.raises(ValueError, match="vertices: expected finite values"):
            build_mesh_hierarchy(bad, f, use_cache=False)
        with pytest.raises(ValueError, match="mesh: the mesh has no faces"):
            build_mesh_hierarchy(v, np.zeros((0, 3), np.int64), use_cache=False)
        with pytest.raises(ValueError, match=r"faces: expected indices in \[0, 162\)"):
            build_mesh_hierarchy(v, f + 1, use_cache=False)


class TestDecimate:
    def test_vertex_count_and_frame(self):
        # a bumpy sphere of radius 40 mm, off the origin
        m = trimesh.creation.icosphere(subdivisions=5, radius=40.0)
        m.vertices += np.random.default_rng(0).normal(size=m.vertices.shape) * 0.2 + [100.0, -50.0, 30.0]
        for target in (2000, 500, 120):
            v, f = decimate(m.vertices, m.faces, target)
            assert abs(len(v) - target) <= 0.05 * target
            assert f.dtype == np.int64 and f.max() == len(v) - 1
            np.testing.assert_allclose(v.min(axis=0), m.vertices.min(axis=0), atol=1.5)
            np.testing.assert_allclose(v.max(axis=0), m.vertices.max(axis=0), atol=1.5)

    def test_bad_target(self):
        m = trimesh.creation.icosphere(subdivisions=1)
        with pytest.raises(ValueError, match="num_vertices: expected an integer >= 4, got 3"):
            decimate(m.vertices, m.faces, 3)


class TestClosestPoints:
    def test_against_trimesh_reference(self):
        rng = np.random.default_rng(0)
        mesh = trimesh.creation.icosphere(subdivisions=1, radius=10.0)
        mesh.vertices += rng.normal(size=mesh.vertices.shape) * 0.5
        pts = rng.normal(size=(500, 3)) * 12.0
        closest, face, bary = closest_points_on_mesh(pts, mesh.vertices, mesh.faces)
        _, dist, _ = trimesh.proximity.closest_point(mesh, pts)
        np.testing.assert_allclose(np.linalg.norm(closest - pts, axis=1), dist, atol=1e-9)
        np.testing.assert_allclose(np.einsum("nk,nkd->nd", bary, mesh.vertices[mesh.faces[face]]), closest, atol=1e-12)
        assert (bary >= 0).all()
        np.testing.assert_allclose(bary.sum(axis=1), 1.0)

    def test_every_voronoi_region_of_one_triangle(self):
        tri = np.array([[0.0, 0, 0], [4, 0, 0], [0, 3, 0]])
        f = np.array([[0, 1, 2]])
        cases = {  # point -> expected barycentric weights
            (-1.0, -1.0, 2.0): (1, 0, 0),  # vertex a
            (6.0, -1.0, -1.0): (0, 1, 0),  # vertex b
            (-1.0, 5.0, 0.5): (0, 0, 1),  # vertex c
            (2.0, -2.0, 1.0): (0.5, 0.5, 0),  # edge ab
            (-2.0, 1.5, 0.0): (0.5, 0, 0.5),  # edge ac
            (1.0, 1.0, 5.0): (1 - 1 / 4 - 1 / 3, 1 / 4, 1 / 3),  # interior: projects to (1, 1, 0)
        }
        # edge bc: the foot of the perpendicular from (4, 3, 0) + outward normal, at the middle of bc
        mid = (tri[1] + tri[2]) / 2
        normal = np.array([3.0, 4.0, 0.0]) / 5.0
        cases[tuple(mid + 2 * normal)] = (0, 0.5, 0.5)
        pts = np.array(list(cases))
        closest, face, bary = closest_points_on_mesh(pts, tri, f)
        np.testing.assert_allclose(bary, np.array(list(cases.values())), atol=1e-12)
        np.testing.assert_array_equal(face, 0)

    def test_bad_points(self):
        with pytest.raises(ValueError, match=r"points: expected shape \(N, 3\)"):
            closest_points_on_mesh(np.zeros((3, 2)), np.eye(3), np.array([[0, 1, 2]]))


class TestCleanMesh:
    def test_clean_mesh_is_identity(self):
        m = trimesh.creation.icosphere(subdivisions=1)
        v, f, kept, counts = clean_mesh(np.asarray(m.vertices), np.asarray(m.faces))
        np.testing.assert_array_equal(v, m.vertices)
        np.testing.assert_array_equal(f, m.faces)
        np.testing.assert_array_equal(kept, np.arange(len(v)))
        assert set(counts.values()) == {0}

    def test_repairs_and_kept_index(self):
        v = np.array([[9.0, 9, 9], [0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 0]])
        f = np.array([[1, 3, 2], [1, 5, 4], [1, 4, 3], [2, 3, 4], [1, 2, 5]])
        v2, f2, kept, counts = clean_mesh(v, f)
        assert counts == {"merged_vertices": 1, "degenerate_faces": 1, "unreferenced_vertices": 1}
        np.testing.assert_array_equal(kept, [1, 2, 3, 4])
        np.testing.assert_array_equal(v2, v[kept])
        np.testing.assert_array_equal(f2, [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])

    def test_mesh_hash(self):
        v, f = np.eye(3), np.array([[0, 1, 2]])
        assert mesh_hash(v, f) == mesh_hash(v.astype(np.float32), f.astype(np.int32))
        assert mesh_hash(v, f) != mesh_hash(v, f[:, ::-1])
        assert mesh_hash(v, f) != mesh_hash(v * 1.000001, f)
