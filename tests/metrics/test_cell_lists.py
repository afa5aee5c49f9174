"""adi's grid of candidate lists (cpp/metrics/cell_lists.hpp): exact, built on demand, shared safely.

The lists replace the KD-tree for most of adi's queries once the cells have been reached often
enough, so every case here runs enough poses to build lists (asserted), then compares both the
first evaluation (lists being built) and a later one (lists in use) against an independent
reference: scipy's cKDTree over the transformed estimate, the BOP toolkit's way.
"""

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from pymeshpose import _core
from pymeshpose.metrics import ModelIndex, adi

MAX_CELLS = 1 << 20  # cell_lists.cpp kMaxCells


def reference_adi(points, R_gt, t_gt, R_est, t_est):
    p = points.astype(np.float64)
    out = []
    for Rg, tg, Re, te in zip(R_gt, t_gt, R_est, t_est):
        est = p @ Re.astype(np.float64).T + te.astype(np.float64)
        gt = p @ Rg.astype(np.float64).T + tg.astype(np.float64)
        out.append(cKDTree(est).query(gt, k=1)[0].mean())
    return np.array(out)


def poses(rng, count, angle_deg=15.0, shift=10.0, lost=0.1, far=0.0):
    """Estimates within angle_deg and ~shift mm of the truth, a fraction `lost` arbitrary, and a
    fraction `far` a metre off (their queries fall outside the grid)."""
    R_gt = Rotation.random(count, random_state=rng.integers(1 << 31)).as_matrix()
    t_gt = np.column_stack(
        [rng.uniform(-150, 150, count), rng.uniform(-100, 100, count), rng.uniform(500, 1500, count)]
    )
    axis = rng.normal(size=(count, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    delta = Rotation.from_rotvec(axis * np.radians(rng.uniform(0, angle_deg, (count, 1))))
    R_est = (delta * Rotation.from_matrix(R_gt)).as_matrix()
    k = rng.random(count) < lost
    R_est[k] = Rotation.random(int(k.sum()), random_state=rng.integers(1 << 31)).as_matrix()
    t_est = t_gt + rng.normal(scale=shift / np.sqrt(3), size=(count, 3))
    t_est[rng.random(count) < far] += [1000.0, 0.0, 0.0]
    return R_gt, t_gt, R_est, t_est


@pytest.fixture
def rng():
    return np.random.default_rng(2026)


def _surface(shared_data, n, seed=0):
    import trimesh

    points, _ = trimesh.sample.sample_surface(
        trimesh.load(shared_data / "lmo" / "models_eval" / "obj_000001.ply"), n, seed=seed
    )
    return np.ascontiguousarray(points)


def _models(rng):
    lattice = np.stack(np.meshgrid(*[np.arange(-6.0, 6.0)] * 3, indexing="ij"), -1).reshape(-1, 3) * 4.0
    return {
        # Exact ties everywhere: equidistant points, queries on cell faces.
        "lattice": lattice,
        "gaussian cloud": rng.normal(scale=[40.0, 30.0, 20.0], size=(1500, 3)),
        # Zero extent along z: the grid is one cell thick plus its margin.
        "plane": np.column_stack([rng.uniform(-50, 50, (1200, 2)), np.zeros(1200)]),
        "line": np.column_stack([np.linspace(-60, 60, 400), np.zeros(400), np.zeros(400)]),
        "duplicates": np.repeat(rng.normal(scale=20.0, size=(300, 3)), 4, axis=0),
        # Two tight clusters a kilometre apart: the cell budget, not the spacing, sets the cell size.
        "far clusters": np.concatenate(
            [rng.normal(scale=5.0, size=(600, 3)), rng.normal(scale=5.0, size=(600, 3)) + [1e6, 0, 0]]
        ),
        "off the origin": rng.normal(scale=25.0, size=(1500, 3)) + [3e4, -2e4, 5e4],
    }


@pytest.mark.parametrize("name", list(_models(np.random.default_rng(0))))
def test_lists_give_the_exact_nearest_point(rng, name):
    points = _models(rng)[name]
    index = ModelIndex(points)
    assert 0 < index._cells.num_cells <= MAX_CELLS
    ps = poses(rng, 60, angle_deg=5.0, shift=3.0, far=0.1)
    reference = reference_adi(points, *ps)
    first = adi(index, *ps)
    assert index._cells.built > 0, "no list was built: the test would only exercise the tree"
    later = adi(index, *ps)
    np.testing.assert_allclose(first, reference, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(later, reference, rtol=1e-12, atol=1e-12)


def test_real_model_lists_are_exact_and_short(shared_data, rng):
    points = _surface(shared_data, 5000)
    index = ModelIndex(points)
    ps = poses(rng, 60)
    first = adi(index, *ps)
    later = adi(index, *ps)
    reference = reference_adi(points, *ps)
    np.testing.assert_allclose(first, reference, rtol=1e-12)
    np.testing.assert_allclose(later, reference, rtol=1e-12)
    cells = index._cells
    # The point of the grid: near the surface a list has about 10 points.
    assert cells.built > 1000 and cells.entries / cells.built < 20


@pytest.mark.parametrize("points_dtype", [np.float32, np.float64])
def test_float32_lists_match_float64(shared_data, rng, points_dtype):
    points = _surface(shared_data, 3000).astype(points_dtype)
    ps32 = [p.astype(np.float32) for p in poses(rng, 40)]
    index = ModelIndex(points.astype(np.float32))
    adi(index, *ps32)
    assert index._cells.built > 0
    ours = adi(index, *ps32)
    reference = reference_adi(points.astype(np.float32), *(p.astype(np.float64) for p in ps32))
    np.testing.assert_allclose(ours, reference, rtol=1e-5)


def test_one_pose_builds_few_lists_and_repeats_build_the_rest(shared_data, rng):
    # Building a list costs about 15 tree queries, so a cell gets one after 8 queries: a one-off
    # pose builds only the few cells its own queries crowd; evaluating it again builds the others.
    points = _surface(shared_data, 4000)
    index = ModelIndex(points)
    R_gt, t_gt, R_est, t_est = (p[0] for p in poses(rng, 1, lost=0.0))
    first = adi(index, R_gt, t_gt, R_est, t_est)
    once = index._cells.built
    for _ in range(10):
        again = adi(index, R_gt, t_gt, R_est, t_est)
    assert once < 50 and index._cells.built > 20 * max(once, 1)
    np.testing.assert_allclose(again, first, rtol=1e-14)
    np.testing.assert_allclose(
        first, reference_adi(points, *(p[None] for p in (R_gt, t_gt, R_est, t_est)))[0], rtol=1e-12
    )


def test_concurrent_evaluations_on_one_index(shared_data, rng):
    # adi runs without the GIL; threads that share an index build and read its lists under a lock.
    points = _surface(shared_data, 3000)
    batches = [poses(rng, 30) for _ in range(8)]
    serial = [adi(ModelIndex(points), *b) for b in batches]
    shared = ModelIndex(points)
    with ThreadPoolExecutor(max_workers=4) as pool:
        concurrent = list(pool.map(lambda b: adi(shared, *b), batches))
    assert shared._cells.built > 0
    for a, b in zip(concurrent, serial):
        np.testing.assert_allclose(a, b, rtol=1e-14)


def test_no_grid_when_all_points_are_equal(rng):
    points = np.tile([[3.0, -1.0, 2.0]], (50, 1))
    index = ModelIndex(points)
    assert index._cells.num_cells == 0
    ps = poses(rng, 20)
    np.testing.assert_allclose(adi(index, *ps), reference_adi(points, *ps), rtol=1e-12)


def test_cell_size_follows_the_point_spacing(shared_data):
    # Four times the points on the same surface: half the spacing, half the cell.
    coarse = ModelIndex(_surface(shared_data, 2000))._cells.cell_size
    fine = ModelIndex(_surface(shared_data, 8000))._cells.cell_size
    assert 1.6 < coarse / fine < 2.5


def test_lists_keep_their_tree_alive(rng):
    points = rng.normal(scale=10.0, size=(500, 3))
    cells = _core.CellLists64(_core.KDTree64(points))  # the tree has no other reference
    out = np.empty(30)
    ps = poses(rng, 30)
    _core.pose_error_adi(cells, *ps, out)
    np.testing.assert_allclose(out, reference_adi(points, *ps), rtol=1e-12)
    with pytest.raises(TypeError):
        _core.CellLists64(_core.KDTree32(points.astype(np.float32)))


@pytest.mark.parametrize("scale", [1e100, 1e150])
def test_huge_coordinates_stay_exact(rng, scale):
    # 1e100: a grid whose cells are 1e99 wide; 1e150: its volume would overflow, so no grid and the
    # tree answers every query.
    points = rng.normal(size=(300, 3)) * scale
    index = ModelIndex(points)
    assert (index._cells.num_cells == 0) == (scale > 1e120)
    R_gt, t_gt, R_est, _ = poses(rng, 40, angle_deg=5.0)
    t_est = t_gt + rng.normal(size=(40, 3)) * scale * 0.01
    reference = reference_adi(points, R_gt, t_gt, R_est, t_est)
    for _ in range(2):
        np.testing.assert_allclose(adi(index, R_gt, t_gt, R_est, t_est), reference, rtol=1e-12)
    if scale < 1e120:
        assert index._cells.built > 0
