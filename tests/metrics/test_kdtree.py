import math
import pickle

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import pymeshpose
from pymeshpose import _core
from pymeshpose.metrics import ModelIndex


def brute_force(points, queries):
    """Nearest point of each query by exhaustive search, in float64."""
    p = points.astype(np.float64)
    q = queries.astype(np.float64)
    d2 = ((q[:, None, :] - p[None, :, :]) ** 2).sum(-1)
    return np.sqrt(d2.min(axis=1)), d2


def check_exact(index, points, queries, rtol):
    dist, idx = index.query(queries)
    ref, d2 = brute_force(points, queries)
    np.testing.assert_allclose(dist, ref, rtol=rtol, atol=0)
    # The returned row is one of the nearest (ties allowed).
    np.testing.assert_allclose(np.sqrt(d2[np.arange(len(queries)), idx]), ref, rtol=rtol, atol=0)


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


@pytest.mark.parametrize("dtype, rtol", [(np.float64, 1e-13), (np.float32, 1e-5)])
def test_random_points_match_brute_force(rng, dtype, rtol):
    points = (rng.uniform(-50, 50, size=(3000, 3))).astype(dtype)
    queries = rng.uniform(-80, 80, size=(500, 3)).astype(dtype)
    check_exact(ModelIndex(points), points, queries, rtol)


def test_clustered_points_match_brute_force(rng):
    centres = rng.uniform(-100, 100, size=(6, 3))
    points = np.concatenate(
        [c + rng.normal(scale=s, size=(700, 3)) for c, s in zip(centres, [1e-3, 0.1, 1, 5, 1e-6, 20])]
    )
    queries = np.concatenate(
        [centres + rng.normal(scale=2, size=(6, 3)) for _ in range(50)] + [rng.uniform(-300, 300, (100, 3))]
    )
    check_exact(ModelIndex(points), points, queries, 1e-13)


def test_surface_points_of_a_real_model(shared_data, rng):
    import trimesh

    mesh = trimesh.load(shared_data / "lmo" / "models_eval" / "obj_000001.ply")
    points, _ = trimesh.sample.sample_surface(mesh, 4000, seed=3)
    queries = points[rng.integers(0, len(points), 600)] + rng.normal(scale=3.0, size=(600, 3))
    check_exact(ModelIndex(points), points, queries, 1e-13)
    vertices = np.asarray(mesh.vertices)
    check_exact(ModelIndex(vertices), vertices, queries, 1e-13)


def test_duplicates_and_grid_ties(rng):
    base = rng.integers(-3, 4, size=(40, 3)).astype(np.float64)
    points = np.repeat(base, 50, axis=0)[rng.permutation(2000)]
    queries = np.concatenate([base, rng.integers(-5, 6, size=(300, 3)).astype(np.float64) / 2])
    index = ModelIndex(points)
    check_exact(index, points, queries, 1e-15)
    dist, _ = index.query(base)
    assert (dist == 0).all()


def test_all_points_equal_keep_a_balanced_tree():
    n = 20000
    index = ModelIndex(np.full((n, 3), 7.0))
    # Splits by count: depth stays logarithmic (a split by value would give depth ~ n / leaf).
    assert index._tree._depth <= math.ceil(math.log2(n)) + 1
    dist, idx = index.query(np.array([[7.0, 7.0, 8.0], [7.0, 7.0, 7.0]]))
    np.testing.assert_array_equal(dist, [1.0, 0.0])
    assert ((0 <= idx) & (idx < n)).all()


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_single_point(dtype):
    index = ModelIndex(np.array([[1.0, 2.0, 3.0]], dtype=dtype))
    dist, idx = index.query(np.array([[1.0, 2.0, 3.0], [4.0, 6.0, 3.0]], dtype=dtype))
    np.testing.assert_allclose(dist, [0.0, 5.0])
    assert dist.dtype == dtype
    np.testing.assert_array_equal(idx, [0, 0])


def test_queries_are_the_points_themselves(rng):
    points = rng.normal(size=(1000, 3))
    dist, idx = ModelIndex(points).query(points)
    assert (dist == 0).all()
    np.testing.assert_array_equal(idx, np.arange(1000))


def test_empty_queries(rng):
    dist, idx = ModelIndex(rng.normal(size=(10, 3))).query(np.zeros((0, 3)))
    assert dist.shape == (0,) and idx.shape == (0,) and idx.dtype == np.int64


def test_result_does_not_depend_on_thread_count(rng):
    points = rng.normal(size=(5000, 3))
    queries = rng.normal(size=(3000, 3))
    index = ModelIndex(points)
    before = pymeshpose.get_num_threads()
    try:
        pymeshpose.set_num_threads(1)
        one = index.query(queries)
        pymeshpose.set_num_threads(2)
        two = index.query(queries)
    finally:
        pymeshpose.set_num_threads(before)
    np.testing.assert_array_equal(one[0], two[0])
    np.testing.assert_array_equal(one[1], two[1])


def test_torch_input_and_copy_semantics(rng):
    points = rng.normal(size=(100, 3))
    index = ModelIndex(torch.from_numpy(points))
    points[:] = 0.0  # the index holds its own copy
    assert not index.points.flags.writeable
    dist, _ = index.query(torch.zeros(1, 3, dtype=torch.float64))
    assert dist[0] > 0
    assert len(index) == 100 and index.dtype == np.float64


def test_pickle_round_trip(rng):
    points = rng.normal(size=(200, 3)).astype(np.float32)
    index = ModelIndex(points)
    clone = pickle.loads(pickle.dumps(index))
    queries = rng.normal(size=(50, 3)).astype(np.float32)
    np.testing.assert_array_equal(index.query(queries)[0], clone.query(queries)[0])


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(*[st.integers(-4, 4)] * 3), min_size=1, max_size=150),
    st.lists(st.tuples(*[st.integers(-12, 12)] * 3), min_size=1, max_size=20),
)
def test_integer_grids_match_brute_force(points, queries):
    p = np.array(points, dtype=np.float64)
    q = np.array(queries, dtype=np.float64) / 2
    check_exact(ModelIndex(p), p, q, 1e-15)


@pytest.mark.parametrize(
    "points, error, match",
    [
        (np.zeros((0, 3)), ValueError, r"points: expected at least one point, got shape \(0, 3\)"),
        (np.zeros((5, 2)), ValueError, r"points: expected shape \(N, 3\), got \(5, 2\)"),
        (np.zeros(3), ValueError, r"points: expected shape \(N, 3\), got \(3,\)"),
        (np.array([[0.0, np.nan, 0.0]]), ValueError, "points: expected finite values"),
        (np.array([[0.0, np.inf, 0.0]]), ValueError, "points: expected finite values"),
        (np.zeros((4, 3), dtype=np.int64), TypeError, "points: expected dtype float32 or float64, got int64"),
        ([[0.0, 0.0, 0.0]], TypeError, "points: expected a numpy array or a torch.Tensor, got list"),
    ],
)
def test_bad_points(points, error, match):
    with pytest.raises(error, match=match):
        ModelIndex(points)


def test_bad_queries(rng):
    index = ModelIndex(rng.normal(size=(10, 3)))
    with pytest.raises(TypeError, match=r"queries: expected dtype float64 \(that of the index\), got float32"):
        index.query(np.zeros((2, 3), dtype=np.float32))
    with pytest.raises(ValueError, match=r"queries: expected shape \(Q, 3\), got \(2, 4\)"):
        index.query(np.zeros((2, 4)))
    with pytest.raises(ValueError, match="queries: expected finite values"):
        index.query(np.array([[0.0, 0.0, np.nan]]))


def test_core_entry_points_validate_directly(rng):
    with pytest.raises(ValueError, match="points: expected finite values, got NaN or inf in row 1"):
        _core.KDTree64(np.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="points: expected at least one point"):
        _core.KDTree32(np.zeros((0, 3), dtype=np.float32))
    with pytest.raises(ValueError, match=r"points: expected shape \(\*, 3\)"):
        _core.KDTree64(np.zeros((4, 4)))
    with pytest.raises(TypeError):
        _core.KDTree64(np.zeros((4, 3), dtype=np.float32))  # no silent cast
    tree = _core.KDTree64(rng.normal(size=(10, 3)))
    q = rng.normal(size=(4, 3))
    with pytest.raises(ValueError, match=r"out_dist: expected shape \(4,\)"):
        _core.kdtree_nearest(tree, q, np.empty(3), np.empty(4, dtype=np.int64))
    with pytest.raises(ValueError, match="queries: expected finite values"):
        _core.kdtree_nearest(tree, np.full((1, 3), np.inf), np.empty(1), np.empty(1, dtype=np.int64))
    with pytest.raises(TypeError):
        _core.kdtree_nearest(tree, q.astype(np.float32), np.empty(4, dtype=np.float32), np.empty(4, dtype=np.int64))
