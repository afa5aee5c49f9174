import numpy as np
import pytest
import torch
from lmo_camera import K
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

import pymeshpose
from pymeshpose import _core
from pymeshpose.metrics import (
    ModelIndex,
    add,
    add_s,
    adi,
    mspd,
    mssd,
    proj2d,
    rotation_error_deg,
    translation_error_mm,
)


# Independent references: the BOP toolkit's formulas (bop_toolkit_lib/pose_error.py), one pose at a
# time, in float64.
def transform(pts, R, t):
    return (R @ pts.T + t.reshape(3, 1)).T


def ref_add(pts, R_gt, t_gt, R_est, t_est):
    return np.linalg.norm(transform(pts, R_est, t_est) - transform(pts, R_gt, t_gt), axis=1).mean()


def ref_adi_brute(pts, R_gt, t_gt, R_est, t_est):
    est, gt = transform(pts, R_est, t_est), transform(pts, R_gt, t_gt)
    d2 = ((gt[:, None, :] - est[None, :, :]) ** 2).sum(-1)
    return np.sqrt(d2.min(axis=1)).mean()


def ref_adi_bop(pts, R_gt, t_gt, R_est, t_est):
    # Exactly the toolkit's way: a tree over the transformed estimate, queried with the GT points.
    return cKDTree(transform(pts, R_est, t_est)).query(transform(pts, R_gt, t_gt), k=1)[0].mean()


def ref_proj(pts, K, R_gt, t_gt, R_est, t_est):
    def project(R, t):
        P = K @ np.hstack((R, t.reshape(3, 1)))
        x = P @ np.hstack((pts, np.ones((len(pts), 1)))).T
        return (x[:2] / x[2]).T

    return np.linalg.norm(project(R_est, t_est) - project(R_gt, t_gt), axis=1).mean()


def random_poses(rng, P, angle=0.2, shift=10.0):
    """GT poses in front of the camera and estimates perturbed by up to ``angle`` rad, ``shift`` mm."""
    R_gt = Rotation.random(P, random_state=rng.integers(1 << 31)).as_matrix()
    t_gt = np.column_stack([rng.uniform(-100, 100, P), rng.uniform(-100, 100, P), rng.uniform(500, 1500, P)])
    delta = Rotation.from_rotvec(rng.normal(size=(P, 3)) * angle / np.sqrt(3))
    R_est = (delta * Rotation.from_matrix(R_gt)).as_matrix()
    t_est = t_gt + rng.normal(scale=shift, size=(P, 3))
    return R_gt, t_gt, R_est, t_est


@pytest.fixture
def rng():
    return np.random.default_rng(7)


@pytest.fixture
def model(rng):
    return rng.normal(scale=[40.0, 30.0, 20.0], size=(600, 3))


def test_add_matches_bop(rng, model):
    poses = random_poses(rng, 12, angle=1.0, shift=30.0)
    ours = add(model, *poses)
    ref = [ref_add(model, *(p[i] for p in poses)) for i in range(12)]
    np.testing.assert_allclose(ours, ref, rtol=1e-12)


@pytest.mark.parametrize("angle", [0.05, 0.5, 3.0])
def test_adi_matches_brute_force_and_bop(rng, model, angle):
    poses = random_poses(rng, 10, angle=angle, shift=15.0)
    ours = adi(model, *poses)
    brute = [ref_adi_brute(model, *(p[i] for p in poses)) for i in range(10)]
    bop = [ref_adi_bop(model, *(p[i] for p in poses)) for i in range(10)]
    np.testing.assert_allclose(ours, brute, rtol=1e-12)
    np.testing.assert_allclose(ours, bop, rtol=1e-12)


def test_proj2d_matches_bop(rng, model):
    poses = random_poses(rng, 12, angle=0.5, shift=20.0)
    ours = proj2d(model, K, *poses)
    ref = [ref_proj(model, K, *(p[i] for p in poses)) for i in range(12)]
    np.testing.assert_allclose(ours, ref, rtol=1e-12)


def test_proj2d_with_skew_and_per_pose_K(rng, model):
    poses = random_poses(rng, 3)
    Ks = np.stack([K, K * [[1.1], [0.9], [1.0]], K + [[0, 3.5, 0], [0, 0, 0], [0, 0, 0]]])
    ours = proj2d(model, Ks, *poses)
    ref = [ref_proj(model, Ks[i], *(p[i] for p in poses)) for i in range(3)]
    np.testing.assert_allclose(ours, ref, rtol=1e-12)


def test_real_model_adi_matches_bop(shared_data, rng):
    import trimesh

    mesh = trimesh.load(shared_data / "lmo" / "models_eval" / "obj_000001.ply")
    vertices = np.asarray(mesh.vertices)
    poses = random_poses(rng, 6, angle=0.3, shift=10.0)
    index = ModelIndex(vertices)
    ours = adi(index, *poses)
    bop = [ref_adi_bop(vertices, *(p[i] for p in poses)) for i in range(6)]
    np.testing.assert_allclose(ours, bop, rtol=1e-12)
    assert (ours <= add(index, *poses) + 1e-9).all()


def test_symmetric_object_has_zero_adi_under_its_symmetry(rng):
    # A model invariant under a half turn about z: the estimate that applies the half turn is as
    # good as the truth for ADI, not for ADD.
    half = rng.normal(scale=30.0, size=(300, 3))
    S = Rotation.from_euler("z", 180, degrees=True).as_matrix()
    model = np.concatenate([half, half @ S.T])
    R_gt, t_gt, _, _ = random_poses(rng, 1)
    R_est = R_gt[0] @ S
    assert adi(model, R_gt[0], t_gt[0], R_est, t_gt[0]) < 1e-12
    assert add(model, R_gt[0], t_gt[0], R_est, t_gt[0]) > 10.0
    assert add_s(model, R_gt[0], t_gt[0], R_est, t_gt[0], symmetric=True) < 1e-12


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_float32_and_float64(rng, model, dtype):
    poses = random_poses(rng, 8)
    pts32 = model.astype(dtype)
    poses32 = [p.astype(dtype) for p in poses]
    # Reference in float64 on the same (rounded) values.
    pts64 = pts32.astype(np.float64)
    poses64 = [p.astype(np.float64) for p in poses32]
    rtol = 1e-12 if dtype == np.float64 else 2e-4
    for ours, ref in [
        (add(pts32, *poses32), [ref_add(pts64, *(p[i] for p in poses64)) for i in range(8)]),
        (adi(pts32, *poses32), [ref_adi_brute(pts64, *(p[i] for p in poses64)) for i in range(8)]),
        (proj2d(pts32, K.astype(dtype), *poses32), [ref_proj(pts64, K, *(p[i] for p in poses64)) for i in range(8)]),
    ]:
        assert ours.dtype == np.float64
        np.testing.assert_allclose(ours, ref, rtol=rtol)


def test_adi_never_exceeds_add(rng, model):
    for angle in (0.01, 0.3, 3.0):
        poses = random_poses(rng, 30, angle=angle, shift=20.0)
        assert (adi(model, *poses) <= add(model, *poses) + 1e-9).all()


def test_identical_poses_give_zero(rng, model):
    R, t, _, _ = random_poses(rng, 5)
    np.testing.assert_array_equal(add(model, R, t, R, t), 0.0)
    np.testing.assert_array_equal(adi(model, R, t, R, t), 0.0)
    np.testing.assert_array_equal(proj2d(model, K, R, t, R, t), 0.0)


def test_batched_equals_per_item(rng, model):
    poses = random_poses(rng, 7, angle=0.4)
    index = ModelIndex(model)
    for fn, args in [(add, (index,)), (adi, (index,)), (proj2d, (index, K))]:
        batch = fn(*args, *poses)
        items = [fn(*args, *(p[i] for p in poses)) for i in range(7)]
        assert all(isinstance(v, float) for v in items)
        np.testing.assert_array_equal(batch, items)


def test_invariance_to_a_common_rigid_transform(rng, model):
    R_gt, t_gt, R_est, t_est = random_poses(rng, 6, angle=0.5)
    A = Rotation.random(random_state=3).as_matrix()
    b = np.array([10.0, -20.0, 30.0])
    moved = (A @ R_gt, t_gt @ A.T + b, A @ R_est, t_est @ A.T + b)
    np.testing.assert_allclose(add(model, *moved), add(model, R_gt, t_gt, R_est, t_est), rtol=1e-10)
    np.testing.assert_allclose(adi(model, *moved), adi(model, R_gt, t_gt, R_est, t_est), rtol=1e-10)


def test_one_gt_broadcasts_over_estimates_and_column_translations(rng, model):
    R_gt, t_gt, R_est, t_est = random_poses(rng, 4)
    ours = adi(model, R_gt[0], t_gt[0].reshape(3, 1), R_est, t_est[:, :, None])
    ref = [ref_adi_brute(model, R_gt[0], t_gt[0], R_est[i], t_est[i]) for i in range(4)]
    np.testing.assert_allclose(ours, ref, rtol=1e-12)


def test_torch_tensors(rng, model):
    poses = random_poses(rng, 3)
    expected = add(model, *poses)
    got = add(torch.from_numpy(model), *(torch.from_numpy(p).requires_grad_() for p in poses))
    assert isinstance(got, np.ndarray) and got.dtype == np.float64
    np.testing.assert_array_equal(got, expected)
    assert isinstance(adi(torch.from_numpy(model), *(torch.from_numpy(p[0]) for p in poses)), float)


def test_array_points_use_a_content_keyed_index(rng, model):
    poses = random_poses(rng, 3, angle=1.0)
    first = adi(model, *poses)
    np.testing.assert_array_equal(adi(model.copy(), *poses), first)
    moved = model + 5.0  # a different model must not hit the cached tree
    np.testing.assert_allclose(
        adi(moved, *poses), [ref_adi_brute(moved, *(p[i] for p in poses)) for i in range(3)], rtol=1e-12
    )


def test_single_point_model(rng):
    point = np.array([[10.0, 0.0, 0.0]])
    R_gt, t_gt, R_est, t_est = random_poses(rng, 2)
    np.testing.assert_allclose(adi(point, R_gt, t_gt, R_est, t_est), add(point, R_gt, t_gt, R_est, t_est), rtol=1e-14)


def test_empty_batch(model):
    empty_R, empty_t = np.zeros((0, 3, 3)), np.zeros((0, 3))
    for out in (
        add(model, empty_R, empty_t, empty_R, empty_t),
        adi(model, empty_R, empty_t, np.eye(3), np.zeros(3)),
        proj2d(model, K, empty_R, empty_t, empty_R, empty_t),
    ):
        assert isinstance(out, np.ndarray) and out.shape == (0,) and out.dtype == np.float64


def test_result_does_not_depend_on_thread_count(rng):
    model = rng.normal(scale=30.0, size=(5000, 3))
    poses = random_poses(rng, 5, angle=0.5)
    before = pymeshpose.get_num_threads()
    try:
        pymeshpose.set_num_threads(1)
        one = [fn(model, *poses) for fn in (add, adi)] + [proj2d(model, K, *poses)]
        pymeshpose.set_num_threads(2)
        two = [fn(model, *poses) for fn in (add, adi)] + [proj2d(model, K, *poses)]
    finally:
        pymeshpose.set_num_threads(before)
    for a, b in zip(one, two):
        np.testing.assert_array_equal(a, b)


def test_proj2d_projects_points_behind_the_camera_as_the_toolkit(rng, model):
    R_gt, t_gt, R_est, t_est = random_poses(rng, 3)
    t_est[1, 2] = 10.0  # the model straddles the camera plane
    t_gt[2, 2] = -800.0  # the whole model behind the camera
    out = proj2d(model, K, R_gt, t_gt, R_est, t_est)
    ref = [ref_proj(model, K, *(p[i] for p in (R_gt, t_gt, R_est, t_est))) for i in range(3)]
    np.testing.assert_allclose(out, ref, rtol=1e-12)
    # a point on the camera plane has no projection
    on_plane = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    assert proj2d(on_plane, K, np.eye(3), np.array([0.0, 0.0, 500.0]), np.eye(3), np.zeros(3)) == np.inf


def test_rotation_and_translation_errors(rng):
    R_gt, t_gt, R_est, t_est = random_poses(rng, 20, angle=2.0)
    ref = [
        np.degrees(np.arccos(np.clip((np.trace(R_est[i] @ np.linalg.inv(R_gt[i])) - 1) / 2, -1, 1))) for i in range(20)
    ]
    np.testing.assert_allclose(rotation_error_deg(R_gt, R_est), ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(translation_error_mm(t_gt, t_est), np.linalg.norm(t_est - t_gt, axis=1), rtol=1e-15)
    tiny = Rotation.from_rotvec([1e-9, 0, 0]).as_matrix()
    assert rotation_error_deg(np.eye(3), tiny) == pytest.approx(np.degrees(1e-9), rel=1e-6)
    flip = Rotation.from_rotvec([0, np.pi, 0]).as_matrix()
    assert rotation_error_deg(np.eye(3), flip) == pytest.approx(180.0, abs=1e-6)
    assert rotation_error_deg(np.eye(3, dtype=np.float32), np.eye(3)) == 0.0
    assert translation_error_mm(np.zeros((3, 1)), np.array([3.0, 4.0, 0.0])) == 5.0


# Bad input: each raises naming the argument, the expected and the actual value.
@pytest.mark.parametrize(
    "mutate, error, match",
    [
        (
            lambda a: {**a, "R_gt": np.zeros((3, 4))},
            ValueError,
            r"R_gt: expected shape \(3, 3\) or \(P, 3, 3\), got \(3, 4\)",
        ),
        (
            lambda a: {**a, "R_est": np.zeros((4, 3, 3, 1))},
            ValueError,
            r"R_est: expected shape \(3, 3\) or \(P, 3, 3\), got \(4, 3, 3, 1\)",
        ),
        (
            lambda a: {**a, "t_gt": np.zeros((4, 2))},
            ValueError,
            r"t_gt: expected shape \(3,\), \(3, 1\), \(P, 3\) or \(P, 3, 1\), got \(4, 2\)",
        ),
        (
            lambda a: {**a, "t_est": np.zeros((3, 3))},
            ValueError,
            r"t_est: expected P = 4 poses \(that of R_gt\), got 3",
        ),
        (
            lambda a: {**a, "R_est": a["R_est"].astype(np.float32)},
            TypeError,
            r"R_est: expected dtype float64 \(that of points\), got float32",
        ),
        (
            lambda a: {**a, "t_gt": a["t_gt"].astype(np.int64)},
            TypeError,
            "t_gt: expected dtype float32 or float64, got int64",
        ),
        (
            lambda a: {**a, "t_gt": [0.0, 0.0, 1.0]},
            TypeError,
            "t_gt: expected a numpy array or a torch.Tensor, got list",
        ),
        (
            lambda a: {**a, "t_gt": np.where(np.arange(12).reshape(4, 3) == 5, np.nan, a["t_gt"])},
            ValueError,
            "t_gt: expected finite values",
        ),
        (lambda a: {**a, "R_gt": np.full((3, 3), np.inf)}, ValueError, "R_gt: expected finite values"),
        (lambda a: {**a, "points": np.zeros((0, 3))}, ValueError, r"points: expected at least one point"),
        (lambda a: {**a, "points": np.zeros((10, 4))}, ValueError, r"points: expected shape \(N, 3\), got \(10, 4\)"),
        (lambda a: {**a, "points": np.full((10, 3), np.nan)}, ValueError, "points: expected finite values"),
    ],
)
@pytest.mark.parametrize("fn", ["add", "adi", "proj2d"])
def test_bad_input(rng, model, mutate, error, match, fn):
    R_gt, t_gt, R_est, t_est = random_poses(rng, 4)
    args = mutate({"points": model, "R_gt": R_gt, "t_gt": t_gt, "R_est": R_est, "t_est": t_est})
    with pytest.raises(error, match=match):
        if fn == "proj2d":
            proj2d(args["points"], K, args["R_gt"], args["t_gt"], args["R_est"], args["t_est"])
        else:
            {"add": add, "adi": adi}[fn](**args)


def test_adi_rejects_a_non_rotation_estimate(rng, model):
    R_gt, t_gt, R_est, t_est = random_poses(rng, 3)
    R_est[2] *= 1.01
    with pytest.raises(
        ValueError, match=r"R_est: expected rotation matrices \(max \|R\^T R - I\| <= 0.0001\), got 0.0201 for pose 2"
    ):
        adi(model, R_gt, t_gt, R_est, t_est)


def test_adi_index_dtype_must_match(rng, model):
    R_gt, t_gt, R_est, t_est = random_poses(rng, 1)
    with pytest.raises(TypeError, match=r"R_gt: expected dtype float32 \(that of points\), got float64"):
        adi(ModelIndex(model.astype(np.float32)), R_gt, t_gt, R_est, t_est)


@pytest.mark.parametrize(
    "bad_K, match",
    [
        (
            np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 2]]),
            r"K: expected a pinhole matrix with last row \(0, 0, 1\), got \[0.0, 0.0, 2.0\] for pose 0",
        ),
        (
            np.array([[0.0, 0, 320], [0, 500, 240], [0, 0, 1]]),
            r"K: expected an invertible matrix \(fx, fy != 0\), got det\(K\) = 0 for pose 0",
        ),
        (np.zeros((2, 3, 3)), r"K: expected P = 4 poses \(that of R_gt\), got 2"),
        (np.eye(4), r"K: expected shape \(3, 3\) or \(P, 3, 3\), got \(4, 4\)"),
        (np.full((3, 3), np.nan), "K: expected finite values"),
    ],
)
def test_proj2d_bad_K(rng, model, bad_K, match):
    with pytest.raises(ValueError, match=match):
        proj2d(model, bad_K, *random_poses(rng, 4))


def test_add_s_needs_a_bool(rng, model):
    with pytest.raises(TypeError, match="symmetric: expected a bool, got str"):
        add_s(model, *random_poses(rng, 1), symmetric="yes")


def test_core_entry_points_validate_directly(rng, model):
    R_gt, t_gt, R_est, t_est = random_poses(rng, 2)
    out = np.empty(2)
    with pytest.raises(ValueError, match=r"t_est: expected shape \(2, 3\), got \(1, 3\)"):
        _core.pose_error_add(model, R_gt, t_gt, R_est, t_est[:1].copy(), out)
    with pytest.raises(ValueError, match=r"out: expected shape \(2,\), got \(3,\)"):
        _core.pose_error_adi(_core.CellLists64(_core.KDTree64(model)), R_gt, t_gt, R_est, t_est, np.empty(3))
    with pytest.raises(ValueError, match="points: expected at least one point"):
        _core.pose_error_add(np.zeros((0, 3)), R_gt, t_gt, R_est, t_est, out)
    with pytest.raises(ValueError, match=r"K: expected a pinhole matrix with last row \(0, 0, 1\) in pose 1"):
        Ks = np.stack([K, K * 2])
        _core.pose_error_proj(model, Ks, R_gt, t_gt, R_est, t_est, out)
    with pytest.raises(ValueError, match="R_gt: expected finite values"):
        _core.pose_error_add(model, np.full((2, 3, 3), np.nan), t_gt, R_est, t_est, out)
    with pytest.raises(TypeError):
        _core.pose_error_add(model.astype(np.float32), R_gt, t_gt, R_est, t_est, out)


# -- MSSD and MSPD (BOP19) ---------------------------------------------------------------------


def _syms_R_t(syms):
    return [(S[:3, :3], S[:3, 3]) for S in syms]


def ref_mssd(pts, R_gt, t_gt, R_est, t_est, syms):
    # the toolkit's loop: the symmetry on the GT side, max over points, min over symmetries
    est = transform(pts, R_est, t_est)
    return min(
        np.linalg.norm(est - transform(pts, R_gt @ Rs, R_gt @ ts + t_gt), axis=1).max() for Rs, ts in _syms_R_t(syms)
    )


def ref_mspd(pts, K, R_gt, t_gt, R_est, t_est, syms):
    def project(R, t):
        x = K @ transform(pts, R, t).T
        return (x[:2] / x[2]).T

    est = project(R_est, t_est)
    return min(np.linalg.norm(est - project(R_gt @ Rs, R_gt @ ts + t_gt), axis=1).max() for Rs, ts in _syms_R_t(syms))


def _half_turn_syms(offset=(0.0, 0.0, 0.0)):
    S = np.eye(4)
    S[:3, :3] = Rotation.from_euler("z", 180, degrees=True).as_matrix()
    S[:3, 3] = np.asarray(offset) - S[:3, :3] @ np.asarray(offset)
    return np.stack([np.eye(4), S])


def test_mssd_mspd_match_the_toolkit(rng, model):
    from pymeshpose.data.objects import symmetry_transforms

    poses = random_poses(rng, 9, angle=1.0, shift=25.0)
    syms = symmetry_transforms(symmetries_continuous=[{"axis": [0, 0, 1], "offset": [0, 0, 5.0]}])
    assert len(syms) == 315
    for S in (None, _half_turn_syms((3.0, -2.0, 0.0)), syms):
        ref_syms = np.eye(4)[None] if S is None else S
        ours = mssd(model, *poses, symmetries=S)
        ref = [ref_mssd(model, *(p[i] for p in poses), ref_syms) for i in range(9)]
        np.testing.assert_allclose(ours, ref, rtol=1e-12)
        ours = mspd(model, K, *poses, symmetries=S)
        ref = [ref_mspd(model, K, *(p[i] for p in poses), ref_syms) for i in range(9)]
        np.testing.assert_allclose(ours, ref, rtol=1e-12)


def test_mssd_mspd_hand_computed():
    pts = np.array([[10.0, 0.0, 0.0], [-10.0, 0.0, 0.0], [0.0, 5.0, 0.0]])
    t = np.array([0.0, 0.0, 1000.0])
    # a shift of 3 mm along x moves every point by 3 mm: the maximum is 3
    assert mssd(pts, np.eye(3), t, np.eye(3), t + [3.0, 0.0, 0.0]) == pytest.approx(3.0, abs=1e-12)
    # a half turn about z: the points at x = +-10 swap (20 mm), the one at y = 5 moves 10 mm
    Rz = Rotation.from_euler("z", 180, degrees=True).as_matrix()
    assert mssd(pts, np.eye(3), t, Rz, t) == pytest.approx(20.0, abs=1e-9)
    # ... and 0 once the half turn is among the object's symmetries (the GT composed with it is the estimate)
    assert mssd(pts, np.eye(3), t, Rz, t, symmetries=_half_turn_syms()) == pytest.approx(0.0, abs=1e-9)
    # MSPD of a lateral shift at 1 m: fx * 3 / 1000 px in u for every point
    assert mspd(pts, K, np.eye(3), t, np.eye(3), t + [3.0, 0.0, 0.0]) == pytest.approx(K[0, 0] * 3e-3, rel=1e-12)
    # points on the camera plane have no projection
    assert mspd(pts, K, np.eye(3), np.zeros(3), np.eye(3), t) == np.inf


def test_mssd_bounds_add_and_mspd_bounds_proj(rng, model):
    poses = random_poses(rng, 20, angle=0.7, shift=20.0)
    assert (mssd(model, *poses) >= add(model, *poses) - 1e-9).all()
    assert (mspd(model, K, *poses) >= proj2d(model, K, *poses) - 1e-9).all()
    # symmetries only lower the error
    assert (mssd(model, *poses, symmetries=_half_turn_syms()) <= mssd(model, *poses) + 1e-12).all()


def test_mssd_mspd_batch_threads_dtypes(rng, model):
    poses = random_poses(rng, 6, angle=0.5)
    S = _half_turn_syms()
    items = [mssd(model, *(p[i] for p in poses), symmetries=S) for i in range(6)]
    np.testing.assert_array_equal(mssd(model, *poses, symmetries=S), items)
    before = pymeshpose.get_num_threads()
    try:
        pymeshpose.set_num_threads(1)
        one = mspd(model, K, *poses, symmetries=S)
        pymeshpose.set_num_threads(2)
        two = mspd(model, K, *poses, symmetries=S)
    finally:
        pymeshpose.set_num_threads(before)
    np.testing.assert_array_equal(one, two)
    p32 = [p.astype(np.float32) for p in poses]
    got = mssd(model.astype(np.float32), *p32, symmetries=S)  # symmetries cast to the points' dtype
    np.testing.assert_allclose(got, mssd(model, *poses, symmetries=S), rtol=2e-4)


@pytest.mark.parametrize(
    "symmetries, match",
    [
        (np.zeros((0, 4, 4)), r"symmetries: expected shape \(S, 4, 4\) with S >= 1"),
        (np.zeros((2, 3, 3)), r"symmetries: expected shape \(S, 4, 4\)"),
        (np.full((1, 4, 4), np.nan), "symmetries: expected finite"),
    ],
)
def test_mssd_bad_symmetries(model, symmetries, match):
    with pytest.raises(ValueError, match=match):
        mssd(model, np.eye(3), np.ones(3), np.eye(3), np.ones(3), symmetries=symmetries)
    with pytest.raises(ValueError, match=match):
        mspd(model, K, np.eye(3), np.ones(3), np.eye(3), np.ones(3), symmetries=symmetries)
