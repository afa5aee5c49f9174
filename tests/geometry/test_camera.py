import json

import cv2
import numpy as np
import pytest
import torch
from lmo_camera import K as LMO_K
from scipy.spatial.transform import Rotation
from torch.autograd import gradcheck
from torch.testing import assert_close

from pymeshpose import _core
from pymeshpose.geometry import allo_to_ego, ego_to_allo, lift_pose, pixel_rays, project, ray_rotation
from pymeshpose.geometry.camera import _project_torch, _ray_rotation_torch

RAY_PATHS = {"core": ray_rotation, "torch": _ray_rotation_torch}
PROJECT_PATHS = {"core": project, "torch": _project_torch}

F64 = torch.float64
# LINEMOD / LM-O intrinsics (pixels)
K = torch.tensor(LMO_K, dtype=F64)
A = torch.tensor([0.0, 0.0, 1.0], dtype=F64)


def gen(seed):
    return torch.Generator().manual_seed(seed)


def pixels(n, seed):
    return torch.rand(n, 2, generator=gen(seed), dtype=F64) * torch.tensor([640.0, 480.0], dtype=F64)


def numpy_ray(uv, K):
    r = np.linalg.inv(K.numpy()) @ np.array([uv[0], uv[1], 1.0])
    return r / np.linalg.norm(r)


def rotations(n, seed):
    return torch.from_numpy(Rotation.random(n, random_state=seed).as_matrix())


class TestRayRotation:
    def test_maps_the_optical_axis_onto_the_ray(self):
        uv = pixels(30, 0)
        Rc = ray_rotation(uv, K)
        ref = torch.from_numpy(np.stack([numpy_ray(p, K) for p in uv.numpy()]))
        assert_close(Rc @ A, ref, atol=1e-15, rtol=0)
        assert_close(pixel_rays(uv, K), ref, atol=1e-15, rtol=0)
        assert_close(Rc.mT @ Rc, torch.eye(3, dtype=F64).expand_as(Rc), atol=1e-15, rtol=0)
        assert_close(torch.linalg.det(Rc), torch.ones(30, dtype=F64))

    def test_is_the_shortest_arc_rotation(self):
        # independent construction: axis a x r / |a x r|, angle acos(a . r), through scipy
        uv = pixels(20, 1)
        Rc = ray_rotation(uv, K)
        for p, R in zip(uv.numpy(), Rc):
            r = numpy_ray(p, K)
            axis = np.cross([0.0, 0.0, 1.0], r)
            rotvec = axis / np.linalg.norm(axis) * np.arccos(r[2])
            assert_close(R, torch.from_numpy(Rotation.from_rotvec(rotvec).as_matrix()), atol=1e-14, rtol=0)

    def test_identity_at_the_principal_point(self):
        Rc = ray_rotation(K[:2, 2].clone(), K)
        assert Rc.shape == (3, 3)
        assert_close(Rc, torch.eye(3, dtype=F64), atol=1e-15, rtol=0)

    def test_batched_intrinsics_and_unbatched_pixel(self):
        Ks = K.expand(4, 3, 3).clone()
        Ks[:, 0, 0] += torch.arange(4, dtype=F64) * 10
        uv = pixels(1, 2)[0]
        Rc = ray_rotation(uv, Ks)
        assert Rc.shape == (4, 3, 3)
        for b in range(4):
            assert_close(Rc[b], ray_rotation(uv, Ks[b]))

    def test_float32(self):
        uv = pixels(5, 3)
        Rc = ray_rotation(uv.float(), K.float())
        assert Rc.dtype == torch.float32
        assert_close(Rc.double(), ray_rotation(uv, K), atol=1e-6, rtol=0)

    @pytest.mark.parametrize("path", RAY_PATHS)
    def test_gradcheck(self, path):
        uv = pixels(3, 4).requires_grad_()
        fn = RAY_PATHS[path]
        # the last row of K is fixed at (0, 0, 1); the other two rows are the parameters
        assert gradcheck(lambda uv, top: fn(uv, torch.cat([top, K[2:]])), (uv, K[:2].clone().requires_grad_()))
        Ks = K.expand(3, 3, 3).clone()
        Ks[:, 0, 1] = torch.tensor([0.0, 1.5, -2.0], dtype=F64)  # skew
        assert gradcheck(
            lambda uv, top: fn(uv, torch.cat([top, Ks[:, 2:]], 1)), (uv, Ks[:, :2].clone().requires_grad_())
        )

    def test_core_equals_torch_path(self):
        uv = pixels(16, 30)
        for Kx in (K, K.expand(16, 3, 3) * torch.tensor([[1.1], [0.9], [1.0]], dtype=F64)):
            G = torch.randn(16, 3, 3, generator=gen(31), dtype=F64)
            out = []
            for fn in RAY_PATHS.values():
                a, k = uv.clone().requires_grad_(), Kx.clone().requires_grad_()
                R = fn(a, k)
                (R * G).sum().backward()
                out.append((R, a.grad, k.grad))
            for x, y in zip(*out):
                assert_close(x, y, atol=1e-12, rtol=1e-10)

    def test_lift_pose_gradient_through_the_ray(self):
        # t = d r uses the rays output of the C++ Function: compare with the torch path
        uv = pixels(4, 32)
        d = torch.full((4,), 700.0, dtype=F64)
        a = uv.clone().requires_grad_()
        _, t = lift_pose(torch.eye(3, dtype=F64), a, d, K)
        t.sum().backward()
        b = uv.clone().requires_grad_()
        r = _ray_rotation_torch(b, K) @ torch.tensor([0.0, 0.0, 1.0], dtype=F64)
        (700.0 * r).sum().backward()
        assert_close(a.grad, b.grad, atol=1e-12, rtol=1e-10)

    @pytest.mark.parametrize("path", RAY_PATHS)
    def test_bad_input(self, path):
        ray_rotation = RAY_PATHS[path]
        uv = pixels(2, 5)
        singular = K.clone()
        singular[0, 0] = 0
        with pytest.raises(ValueError, match="K: expected an invertible matrix"):
            ray_rotation(uv, singular)
        with pytest.raises(ValueError, match="K: expected finite values"):
            ray_rotation(uv, K * float("nan"))
        with pytest.raises(ValueError, match=r"K: expected a pinhole matrix with last row \(0, 0, 1\)"):
            ray_rotation(uv, K * 2)
        with pytest.raises(ValueError, match=r"K: expected shape \(3, 3\) or \(B, 3, 3\), got \(3, 4\)"):
            ray_rotation(uv, torch.zeros(3, 4, dtype=F64))
        with pytest.raises(ValueError, match=r"uv: expected shape \(2,\) or \(B, 2\), got \(2, 3\)"):
            ray_rotation(torch.zeros(2, 3, dtype=F64), K)
        with pytest.raises(TypeError, match="K: expected dtype float64 .that of uv., got float32"):
            ray_rotation(uv, K.float())
        with pytest.raises(ValueError, match="K: expected batch size 2 .that of uv., got 3"):
            ray_rotation(uv, K.expand(3, 3, 3))
        with pytest.raises(ValueError, match="uv: expected finite values"):
            ray_rotation(torch.tensor([float("inf"), 0.0], dtype=F64), K)

    def test_empty_batch(self):
        assert ray_rotation(torch.zeros(0, 2, dtype=F64), K).shape == (0, 3, 3)
        # one pixel seen by a batch of 0 cameras: the C++ and the torch path agree on an empty batch
        uv, k = torch.tensor([1.0, 2.0], dtype=F64), K.expand(0, 3, 3)
        assert ray_rotation(uv, k).shape == (0, 3, 3)
        assert _ray_rotation_torch(uv, k).shape == (0, 3, 3)


class TestPoses:
    def test_lift_pose_places_the_centroid_on_its_pixel_at_its_distance(self):
        uv, Ra = pixels(10, 6), rotations(10, 7)
        d = torch.rand(10, generator=gen(8), dtype=F64) * 1000 + 300
        R, t = lift_pose(Ra, uv, d, K)
        assert_close(t.norm(dim=-1), d)
        assert_close(project(t[:, None], K)[:, 0], uv, atol=1e-9, rtol=0)
        assert_close(R, ray_rotation(uv, K) @ Ra)
        assert_close(t, (ray_rotation(uv, K) @ (d[:, None] * A)[..., None])[..., 0])

    def test_round_trips(self):
        uv, Ra = pixels(10, 9), rotations(10, 10)
        d = torch.full((10,), 800.0, dtype=F64)
        R, t = lift_pose(Ra, uv, d, K)
        assert_close(ego_to_allo(R, t), Ra, atol=1e-14, rtol=0)
        assert_close(allo_to_ego(Ra, uv, K), R, atol=1e-14, rtol=0)
        assert_close(allo_to_ego(Ra, t), R, atol=1e-14, rtol=0)
        assert_close(allo_to_ego(ego_to_allo(R, t), t), R, atol=1e-14, rtol=0)

    def test_real_ground_truth_round_trip(self, shared_data):
        gt = json.loads((shared_data / "lmo" / "test" / "000002" / "scene_gt.json").read_text())
        objs = [o for v in gt.values() for o in v]
        R = torch.tensor([o["cam_R_m2c"] for o in objs], dtype=F64).reshape(-1, 3, 3)
        t = torch.tensor([o["cam_t_m2c"] for o in objs], dtype=F64)
        uv = project(t[:, None], K)[:, 0]
        R2, t2 = lift_pose(ego_to_allo(R, t), uv, t.norm(dim=-1), K)
        assert_close(R2, R, atol=1e-12, rtol=0)
        assert_close(t2, t, atol=1e-9, rtol=0)

    def test_allocentric_rotation_is_invariant_to_moving_along_the_ray(self):
        R, t = rotations(1, 11)[0], torch.tensor([50.0, -80.0, 900.0], dtype=F64)
        assert_close(ego_to_allo(R, t), ego_to_allo(R, 3.0 * t))

    def test_shapes_broadcast(self):
        Ra = rotations(1, 12)[0]
        R, t = lift_pose(Ra, pixels(4, 13), torch.tensor(500.0, dtype=F64), K)
        assert R.shape == (4, 3, 3) and t.shape == (4, 3)
        R, t = lift_pose(Ra, pixels(1, 14)[0], torch.tensor(500.0, dtype=F64), K)
        assert R.shape == (3, 3) and t.shape == (3,)

    def test_gradcheck(self):
        Ra, uv = rotations(2, 15).requires_grad_(), pixels(2, 16).requires_grad_()
        d = torch.tensor([400.0, 700.0], dtype=F64, requires_grad=True)
        assert gradcheck(lambda *a: lift_pose(*a, K), (Ra, uv, d))
        t = torch.tensor([[10.0, 20.0, 500.0], [-100.0, 5.0, 300.0]], dtype=F64, requires_grad=True)
        assert gradcheck(ego_to_allo, (Ra, t))

    def test_bad_input(self):
        Ra, uv = rotations(2, 17), pixels(2, 18)
        with pytest.raises(ValueError, match="distance: expected values > 0"):
            lift_pose(Ra, uv, torch.tensor([1.0, -1.0], dtype=F64), K)
        with pytest.raises(ValueError, match=r"distance: expected shape \(\) or \(B,\), got \(2, 1\)"):
            lift_pose(Ra, uv, torch.ones(2, 1, dtype=F64), K)
        with pytest.raises(ValueError, match="t: expected t_z > 0"):
            ego_to_allo(Ra, torch.tensor([[0.0, 0, 100], [0, 0, -5]], dtype=F64))
        with pytest.raises(ValueError, match="K: expected the .3, 3. intrinsics when uv_or_t holds pixels"):
            allo_to_ego(Ra, uv)
        with pytest.raises(ValueError, match=r"uv_or_t: expected shape .* got \(2, 4\)"):
            allo_to_ego(Ra, torch.zeros(2, 4, dtype=F64), K)
        with pytest.raises(ValueError, match="uv: expected batch size 2 .that of R_allo., got 3"):
            lift_pose(Ra, pixels(3, 19), torch.tensor(1.0, dtype=F64), K)
        with pytest.raises(ValueError, match=r"R_allo: expected shape \(3, 3\) or \(B, 3, 3\), got \(2, 2\)"):
            allo_to_ego(torch.eye(2, dtype=F64), uv, K)


class TestProject:
    def test_matches_cv2_project_points(self):
        pts = torch.randn(100, 3, generator=gen(20), dtype=F64) * 50
        R, t = rotations(1, 21)[0], torch.tensor([30.0, -20.0, 800.0], dtype=F64)
        rvec, _ = cv2.Rodrigues(R.numpy())
        ref, _ = cv2.projectPoints(pts.numpy(), rvec, t.numpy(), K.numpy(), np.zeros(5))
        assert_close(project(pts, K, R, t), torch.from_numpy(ref[:, 0]), atol=1e-9, rtol=0)
        # camera-frame points (no pose)
        cam = pts @ R.mT + t
        assert_close(project(cam, K), torch.from_numpy(ref[:, 0]), atol=1e-9, rtol=0)

    def test_batched_poses_and_float32(self):
        pts = torch.randn(7, 3, generator=gen(22), dtype=F64) * 50
        R, t = rotations(3, 23), torch.tensor([[0.0, 0, 500], [10, 10, 700], [-30, 5, 900]], dtype=F64)
        uv = project(pts, K, R, t)
        assert uv.shape == (3, 7, 2)
        for b in range(3):
            assert_close(uv[b], project(pts, K, R[b], t[b]))
        uv32 = project(pts.float(), K.float(), R.float(), t.float())
        assert uv32.dtype == torch.float32
        assert_close(uv32.double(), uv, atol=1e-3, rtol=0)

    def test_principal_point_is_the_optical_axis(self):
        assert_close(project(torch.tensor([[0.0, 0.0, 123.0]], dtype=F64), K)[0], K[:2, 2])

    def test_core_equals_torch_path(self):
        pts = torch.randn(2, 501, 3, generator=gen(33), dtype=F64) * 50
        R, t = rotations(2, 34), torch.tensor([[0.0, 0, 500], [10, 10, 700]], dtype=F64)
        Ks = K.expand(2, 3, 3).clone()
        Ks[1, 0, 1] = 2.0
        for args in ((pts, K, R, t), (pts[0], Ks, R, t), (pts, K, None, t), (pts[0] + t[0], K, None, None)):
            assert_close(project(*args), _project_torch(*args), atol=1e-9, rtol=0)
        for dtype in (torch.float32, torch.float64):
            a = [x.to(dtype) for x in (pts, Ks, R, t)]
            assert_close(project(*a), _project_torch(*a))

    def test_points_behind_the_camera_are_nan_without_gradient_too(self):
        pts = torch.tensor([[0.0, 0.0, 100.0], [1.0, 2.0, 0.0], [1.0, 2.0, -50.0]], dtype=F64)
        for fn in PROJECT_PATHS.values():
            uv = fn(pts, K)
            assert torch.isfinite(uv[0]).all() and torch.isnan(uv[1:]).all()

    def test_points_behind_the_camera_are_nan_with_zero_gradient(self):
        pts = torch.tensor([[0.0, 0.0, 100.0], [1.0, 2.0, 0.0], [1.0, 2.0, -50.0]], dtype=F64, requires_grad=True)
        uv = project(pts, K)
        assert torch.isfinite(uv[0]).all() and torch.isnan(uv[1:]).all()
        uv[0].sum().backward()
        assert torch.isfinite(pts.grad).all() and (pts.grad[1:] == 0).all()

    def test_gradcheck(self):
        pts = (torch.randn(5, 3, generator=gen(24), dtype=F64) * 50).requires_grad_()
        R = rotations(1, 25)[0].requires_grad_()
        t = torch.tensor([3.0, 4.0, 600.0], dtype=F64, requires_grad=True)
        top = K[:2].clone().requires_grad_()
        assert gradcheck(lambda p, top, R, t: project(p, torch.cat([top, K[2:]]), R, t), (pts, top, R, t))

    @pytest.mark.parametrize("path", PROJECT_PATHS)
    def test_bad_input(self, path):
        project = PROJECT_PATHS[path]
        pts = torch.zeros(4, 3, dtype=F64)
        with pytest.raises(ValueError, match=r"points: expected shape \(N, 3\) or \(B, N, 3\), got \(4, 2\)"):
            project(torch.zeros(4, 2, dtype=F64), K)
        with pytest.raises(ValueError, match=r"t: expected shape \(3,\) or \(B, 3\), got \(2,\)"):
            project(pts, K, t=torch.zeros(2, dtype=F64))
        with pytest.raises(TypeError, match="R: expected dtype float64 .that of points., got float32"):
            project(pts, K, R=torch.eye(3))
        with pytest.raises(ValueError, match="R: expected batch size 2 .that of points., got 3"):
            project(torch.zeros(2, 4, 3, dtype=F64), K, R=rotations(3, 26))
        with pytest.raises(ValueError, match="points: expected finite values"):
            project(torch.full((4, 3), float("nan"), dtype=F64), K)
        with pytest.raises(ValueError, match="t: expected finite values"):
            project(pts, K, t=torch.tensor([0.0, float("inf"), 1.0], dtype=F64))
        with pytest.raises(ValueError, match="K: expected an invertible matrix"):
            project(pts, K * torch.tensor([[0.0], [1.0], [1.0]], dtype=F64))


def test_core_entry_points_validate_shapes():
    uv, k = np.zeros((2, 2)), np.tile(K.numpy(), (3, 1, 1))
    with pytest.raises(ValueError, match="K: expected leading size 1 or 2, got 3"):
        _core.ray_rotation_forward(uv, k, np.zeros((2, 3)), np.zeros((2, 3, 3)))
    with pytest.raises(ValueError, match=r"rot: expected shape \(2, 3, 3\)"):
        _core.ray_rotation_forward(uv, k[:1], np.zeros((2, 3)), np.zeros((1, 3, 3)))
    with pytest.raises(ValueError, match=r"grad_K: expected shape \(1, 3, 3\)"):
        _core.ray_rotation_backward(uv, k[:1], np.zeros(0), np.zeros((2, 3, 3)), np.zeros(0), np.zeros((2, 3, 3)))
    with pytest.raises(ValueError, match=r"points: expected shape \(\*, 4, 3\)"):
        _core.project_points(np.zeros((1, 5, 3)), k[:1], np.zeros((1, 3, 3)), np.zeros((1, 3)), np.zeros((1, 4, 2)))
    with pytest.raises(TypeError):  # no silent float32 -> float64 conversion
        _core.project_points(
            np.zeros((1, 4, 3), np.float32), k[:1], np.zeros((1, 3, 3)), np.zeros((1, 3)), np.zeros((1, 4, 2))
        )

    def test_empty(self):
        assert project(torch.zeros(0, 3, dtype=F64), K).shape == (0, 2)
        assert project(torch.zeros(0, 5, 3, dtype=F64), K).shape == (0, 5, 2)
