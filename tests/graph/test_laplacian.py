import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import torch
import trimesh

from pymeshpose import _core
from pymeshpose.graph import adjacency, laplacian, largest_eigenvalue, mesh_edges, scaled_laplacian


@pytest.fixture(scope="module")
def sphere():
    m = trimesh.creation.icosphere(subdivisions=3)
    return np.asarray(m.faces, dtype=np.int64), len(m.vertices)


def reference_laplacian(faces: np.ndarray, num_vertices: int) -> sp.csr_matrix:
    """L = I - D^-1/2 W D^-1/2 with scipy, isolated vertices keeping L_ii = 1."""
    pairs = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    w = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(num_vertices, num_vertices))
    w = ((w + w.T) > 0).astype(np.float64)
    deg = np.asarray(w.sum(axis=1)).ravel()
    dinv = np.divide(1.0, np.sqrt(deg), out=np.zeros_like(deg), where=deg > 0)
    return (sp.identity(num_vertices) - sp.diags(dinv) @ w @ sp.diags(dinv)).tocsr()


def to_scipy(lap: torch.Tensor) -> sp.csr_matrix:
    return sp.csr_matrix(
        (lap.values().double().numpy(), lap.col_indices().numpy(), lap.crow_indices().numpy()), shape=lap.shape
    )


class TestMeshEdges:
    def test_matches_trimesh(self, sphere):
        faces, nv = sphere
        edges = mesh_edges(torch.from_numpy(faces), nv)
        ref = np.unique(np.sort(trimesh.Trimesh(np.zeros((nv, 3)), faces, process=False).edges_unique, axis=1), axis=0)
        assert edges.dtype == torch.int64
        np.testing.assert_array_equal(edges.numpy(), ref)
        assert len(edges) == 3 * len(faces) // 2  # a closed triangle mesh: E = 3F / 2

    def test_numpy_int32_and_inferred_count(self, sphere):
        faces, nv = sphere
        np.testing.assert_array_equal(mesh_edges(faces.astype(np.int32)).numpy(), mesh_edges(faces, nv).numpy())

    def test_degenerate_face_makes_no_self_loop(self):
        edges = mesh_edges(torch.tensor([[0, 0, 1], [2, 2, 2]]), 3)
        np.testing.assert_array_equal(edges.numpy(), [[0, 1]])

    def test_no_faces(self):
        assert mesh_edges(torch.zeros((0, 3), dtype=torch.int64)).shape == (0, 2)
        assert mesh_edges(np.zeros((0, 3), dtype=np.int64), 5).shape == (0, 2)

    @pytest.mark.parametrize(
        "faces, nv, error, match",
        [
            (torch.zeros((2, 3)), 3, TypeError, r"faces: expected dtype int32 or int64, got float32"),
            (np.zeros((2, 3)), 3, TypeError, r"faces: expected dtype int32 or int64, got float64"),
            ([[0, 1, 2]], 3, TypeError, r"faces: expected a torch.Tensor, got list"),
            (torch.zeros((2, 4), dtype=torch.int64), 3, ValueError, r"faces: expected shape \(F, 3\), got \(2, 4\)"),
            (torch.tensor([[0, 1, -1]]), 3, ValueError, r"faces: expected vertex indices in \[0, 3\), got -1"),
            (torch.tensor([[0, 1, -1]]), None, ValueError, r"faces: expected vertex indices >= 0, got -1"),
            (torch.tensor([[0, 1, 3]]), 3, ValueError, r"faces: expected vertex indices in \[0, 3\), got 3"),
            (torch.tensor([[0, 1, 2]]), -1, ValueError, r"num_vertices: expected an integer >= 0, got -1"),
        ],
    )
    def test_bad_input(self, faces, nv, error, match):
        with pytest.raises(error, match=match):
            mesh_edges(faces, nv)


class TestAdjacency:
    @pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
    def test_equals_dense_reference_and_builds_the_laplacian(self, sphere, dtype):
        faces, nv = sphere
        w = adjacency(torch.from_numpy(faces), nv, dtype=dtype)
        assert w.layout == torch.sparse_csr and w.dtype == dtype and w.shape == (nv, nv)
        ref = np.zeros((nv, nv))
        for a, b, c in faces:  # every side of every face, both directions
            for i, j in ((a, b), (b, c), (c, a)):
                ref[i, j] = ref[j, i] = 1.0
        np.testing.assert_array_equal(w.to_dense().double().numpy(), ref)
        cols = w.col_indices().numpy()
        for i in range(nv):  # sorted columns in every row
            row = cols[w.crow_indices()[i] : w.crow_indices()[i + 1]]
            assert (np.diff(row) > 0).all()
        # L = I - D^-1/2 W D^-1/2
        d = ref.sum(1)
        lap = np.eye(nv) - ref / np.sqrt(np.outer(d, d))
        np.testing.assert_allclose(laplacian(faces, nv, dtype=torch.float64).to_dense().numpy(), lap, atol=1e-12)

    def test_degenerate_faces_isolated_vertices_and_no_faces(self):
        w = adjacency(np.array([[0, 1, 1], [1, 2, 0]]), 5, dtype=torch.float64).to_dense().numpy()
        ref = np.zeros((5, 5))
        ref[0, 1] = ref[1, 0] = ref[1, 2] = ref[2, 1] = ref[0, 2] = ref[2, 0] = 1
        np.testing.assert_array_equal(w, ref)  # no self-loop from the degenerate face; 3, 4 isolated
        assert adjacency(np.zeros((0, 3), np.int64), 3).to_dense().abs().sum() == 0
        assert adjacency(np.zeros((0, 3), np.int64), 0).shape == (0, 0)

    def test_bad_input(self):
        with pytest.raises(ValueError, match=r"faces: expected vertex indices in \[0, 3\)"):
            adjacency(np.array([[0, 1, 3]]), 3)
        with pytest.raises(TypeError, match="faces"):
            adjacency(np.array([[0.0, 1, 2]]), 3)
        with pytest.raises(TypeError, match="dtype"):
            adjacency(np.array([[0, 1, 2]]), 3, dtype=torch.int64)


class TestLaplacian:
    @pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
    def test_matches_scipy_with_isolated_vertices(self, sphere, dtype):
        faces, nv = sphere
        lap = laplacian(faces, nv + 3, dtype=dtype)  # the last 3 vertices are in no face
        assert lap.layout == torch.sparse_csr and lap.dtype == dtype and lap.shape == (nv + 3, nv + 3)
        ref = reference_laplacian(faces, nv + 3).toarray()
        tol = 1e-6 if dtype == torch.float32 else 1e-14
        np.testing.assert_allclose(lap.to_dense().double().numpy(), ref, atol=tol)
        np.testing.assert_array_equal(np.diag(ref)[-3:], 1.0)

    def test_layout_sorted_columns_diagonal_stored(self, sphere):
        faces, nv = sphere
        lap = laplacian(faces, nv, dtype=torch.float64)
        indptr, indices = lap.crow_indices().numpy(), lap.col_indices().numpy()
        assert lap.values().numel() == 2 * len(mesh_edges(faces, nv)) + nv
        rows = np.repeat(np.arange(nv), np.diff(indptr))
        assert (np.diff(indices)[rows[1:] == rows[:-1]] > 0).all()  # strictly increasing within a row
        assert np.array_equal(np.unique(rows[indices == rows]), np.arange(nv))  # every diagonal entry stored
        s = to_scipy(lap)
        assert abs(s - s.T).max() == 0

    def test_single_vertex_and_empty(self):
        one = laplacian(torch.zeros((0, 3), dtype=torch.int64), 1)
        np.testing.assert_array_equal(one.to_dense().numpy(), [[1.0]])
        empty = laplacian(torch.zeros((0, 3), dtype=torch.int64), 0)
        assert empty.shape == (0, 0) and empty.values().numel() == 0

    def test_bad_dtype(self, sphere):
        faces, nv = sphere
        with pytest.raises(TypeError, match=r"dtype: expected torch.float32 or torch.float64, got torch.int64"):
            laplacian(faces, nv, dtype=torch.int64)

    def test_out_of_range_names_the_face(self):
        with pytest.raises(ValueError, match=r"faces: expected vertex indices in \[0, 2\), got 2 at face 1"):
            laplacian(torch.tensor([[0, 1, 1], [0, 1, 2]]), 2)


class TestLargestEigenvalue:
    @pytest.mark.parametrize("subdivisions", [2, 3, 4])
    def test_matches_eigsh(self, subdivisions):
        m = trimesh.creation.icosphere(subdivisions=subdivisions)
        lap = laplacian(m.faces, len(m.vertices), dtype=torch.float64)
        ref = spla.eigsh(reference_laplacian(np.asarray(m.faces), len(m.vertices)), k=1, which="LA")[0][0]
        value = largest_eigenvalue(lap)
        assert value == pytest.approx(ref, abs=1e-9)
        assert 1.0 <= value <= 2.0

    def test_random_symmetric_matrix_and_coo(self):
        rng = np.random.default_rng(0)
        a = sp.random(300, 300, density=0.05, random_state=rng)
        a = (a + a.T).tocsr()
        ref = spla.eigsh(a, k=1, which="LA")[0][0]
        coo = torch.sparse_coo_tensor(np.vstack(a.nonzero()), a[a.nonzero()].A1, size=a.shape, check_invariants=True)
        assert largest_eigenvalue(coo) == pytest.approx(ref, abs=1e-9)

    def test_bipartite_graph_reaches_two(self):
        # A 4-cycle (two triangles would not be bipartite): the normalised Laplacian's top is exactly 2.
        lap = torch.tensor([[1.0, -0.5, 0, -0.5], [-0.5, 1, -0.5, 0], [0, -0.5, 1, -0.5], [-0.5, 0, -0.5, 1]])
        assert largest_eigenvalue(lap.double().to_sparse_csr()) == pytest.approx(2.0, abs=1e-12)

    def test_bad_input(self):
        with pytest.raises(
            TypeError, match=r"lap: expected layout torch.sparse_csr \(or sparse_coo\), got torch.strided"
        ):
            largest_eigenvalue(torch.eye(3))
        with pytest.raises(
            ValueError, match=r"lap: expected a square matrix of shape \(V, V\) with V >= 1, got \(2, 3\)"
        ):
            largest_eigenvalue(torch.ones(2, 3).to_sparse_csr())
        with pytest.raises(ValueError, match=r"tol: expected a finite number > 0, got 0"):
            largest_eigenvalue(torch.eye(3).to_sparse_csr(), tol=0)
        with pytest.raises(ValueError, match=r"lap: expected finite values, got NaN or inf"):
            largest_eigenvalue(torch.tensor([[1.0, float("nan")], [0.0, 1.0]]).to_sparse_csr())
        for bad in (True, float("nan"), -1e-3):
            with pytest.raises(ValueError, match=r"tol: expected a finite number > 0"):
                largest_eigenvalue(torch.eye(3).to_sparse_csr(), tol=bad)
        for bad in (0, 2.0, True, np.bool_(True)):
            with pytest.raises(ValueError, match=r"max_iter: expected an integer >= 1"):
                largest_eigenvalue(torch.eye(3).to_sparse_csr(), max_iter=bad)

    def test_numpy_scalar_arguments(self, sphere):
        faces, nv = sphere
        lap = laplacian(faces, nv, dtype=torch.float64)
        assert largest_eigenvalue(lap, tol=np.float32(1e-6), max_iter=np.int64(500)) == pytest.approx(
            largest_eigenvalue(lap, tol=1e-6, max_iter=500), abs=0
        )


class TestScaledLaplacian:
    def test_is_two_l_over_lambda_minus_identity(self, sphere):
        faces, nv = sphere
        lap = to_scipy(laplacian(faces, nv, dtype=torch.float64))
        lam = spla.eigsh(lap, k=1, which="LA")[0][0]
        scaled = scaled_laplacian(torch.from_numpy(faces), nv, dtype=torch.float64)
        np.testing.assert_allclose(scaled.to_dense().numpy(), (2 * lap / lam - sp.identity(nv)).toarray(), atol=1e-12)
        s = to_scipy(scaled)
        low, high = spla.eigsh(s, k=1, which="SA")[0][0], spla.eigsh(s, k=1, which="LA")[0][0]
        assert low >= -1 - 1e-9 and high == pytest.approx(1.0, abs=1e-9)

    def test_given_lambda_max(self, sphere):
        faces, nv = sphere
        scaled = scaled_laplacian(faces, nv, lambda_max=2.0)
        lap = laplacian(faces, nv)
        torch.testing.assert_close(scaled.to_dense(), lap.to_dense() - torch.eye(nv))
        assert scaled.dtype == torch.float32

    def test_degenerate(self):
        none = torch.zeros((0, 3), dtype=torch.int64)
        np.testing.assert_array_equal(scaled_laplacian(none, 1).to_dense().numpy(), [[1.0]])  # L = [1], lambda = 1
        assert scaled_laplacian(none, 0).shape == (0, 0)
        # Two isolated vertices beside an edge: their rows are 2/lambda - 1 on the diagonal only.
        s = scaled_laplacian(torch.tensor([[0, 1, 1]]), 4, dtype=torch.float64).to_dense().numpy()
        np.testing.assert_allclose(s, [[0, -1, 0, 0], [-1, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]])

    @pytest.mark.parametrize(
        "lambda_max, error, match",
        [
            (0.0, ValueError, r"lambda_max: expected a finite number > 0, got 0.0"),
            (float("nan"), ValueError, r"lambda_max: expected a finite number > 0, got nan"),
            ("2", TypeError, r"lambda_max: expected a float or None, got str"),
        ],
    )
    def test_bad_lambda_max(self, sphere, lambda_max, error, match):
        faces, nv = sphere
        with pytest.raises(error, match=match):
            scaled_laplacian(faces, nv, lambda_max=lambda_max)

    @pytest.mark.parametrize(
        "dtype, tiny, smallest_ok", [(torch.float32, 1e-39, 1e-38), (torch.float64, 1e-308, 1e-307)]
    )
    def test_lambda_max_whose_scale_overflows_the_dtype(self, sphere, dtype, tiny, smallest_ok):
        # 2 / lambda_max beyond the dtype's range would fill L~ with inf
        faces, nv = sphere
        with pytest.raises(
            ValueError,
            match=r"lambda_max: expected a number for which 2 / lambda_max is finite in "
            + str(dtype).replace("torch.", ""),
        ):
            scaled_laplacian(faces, nv, lambda_max=tiny, dtype=dtype)
        assert torch.isfinite(scaled_laplacian(faces, nv, lambda_max=smallest_ok, dtype=dtype).values()).all()


class TestCoreEntryPoints:
    """The C++ entry points validate what the Python layer would have (reachable directly)."""

    def test_mesh_edges_out_shape(self):
        with pytest.raises(ValueError, match=r"out: expected shape \(3, 2\), got \(2, 2\)"):
            _core.mesh_edges(np.array([[0, 1, 2]]), 3, np.empty((2, 2), dtype=np.int64))

    def test_laplacian_csr_rejects_unsorted_edges(self):
        out = (np.empty(4, np.int64), np.empty(7, np.int64), np.empty(7))
        with pytest.raises(ValueError, match=r"edges: expected unique rows in increasing order"):
            _core.laplacian_csr(np.array([[1, 2], [0, 1]]), 3, 1.0, 0.0, *out)
        with pytest.raises(ValueError, match=r"edges: expected 0 <= i < j < 3, got \(1, 1\)"):
            _core.laplacian_csr(np.array([[0, 1], [1, 1]]), 3, 1.0, 0.0, *out)

    def test_laplacian_csr_no_float_cast(self):
        with pytest.raises(TypeError):
            _core.laplacian_csr(
                np.array([[0, 1]]), 2, 1.0, 0.0, np.empty(3, np.int64), np.empty(4, np.int64), np.empty(4, np.float16)
            )

    @pytest.mark.parametrize(
        "indptr, indices, match",
        [
            ([1, 2, 2], [0, 1], r"expected indptr\[0\] == 0"),
            ([0, 2, 1], [0, 1], r"expected a nondecreasing indptr"),
            ([0, 1, 3], [0, 1], r"expected indptr\[-1\] == nnz == 2, got 3"),
            ([0, 1, 2], [0, 2], r"expected column indices in \[0, 2\), got 2"),
            ([0, 1, 2], [-1, 0], r"expected column indices in \[0, 2\), got -1"),
        ],
    )
    def test_malformed_csr(self, indptr, indices, match):
        with pytest.raises(ValueError, match=match):
            _core.csr_largest_eigenvalue(np.array(indptr), np.array(indices), np.ones(2), 1e-8, 100)
