import json
import math

import numpy as np
import pytest
import torch
from scipy import stats
from scipy.spatial.transform import Rotation
from torch.autograd import gradcheck
from torch.testing import assert_close

from pymeshpose.geometry import (
    axis_angle_to_matrix,
    matrix_to_axis_angle,
    matrix_to_rotation_6d,
    orthonormalize,
    random_rotations,
    rotation_6d_to_matrix,
    rotation_angle,
    skew,
)

F64 = torch.float64


def gen(seed):
    return torch.Generator().manual_seed(seed)


def scipy_rotations(n, seed):
    return torch.from_numpy(Rotation.random(n, random_state=seed).as_matrix())


def rotvec_with_angle(angle, seed):
    axis = torch.randn(3, generator=gen(seed), dtype=F64)
    return axis / axis.norm() * angle


class TestSkew:
    def test_is_the_cross_product(self):
        v, y = torch.randn(2, 5, 3, generator=gen(0), dtype=F64)
        assert_close(skew(v) @ y[..., None], torch.linalg.cross(v, y)[..., None])

    def test_bad_input(self):
        with pytest.raises(ValueError, match=r"v: expected shape \(\.\.\., 3\), got \(4,\)"):
            skew(torch.zeros(4))


class TestOrthonormalize:
    def test_matches_numpy_svd_reference(self):
        m = torch.randn(20, 3, 3, generator=gen(1), dtype=F64)
        u, _, vt = np.linalg.svd(m.numpy())
        d = np.sign(np.linalg.det(u @ vt))
        ref = u @ (np.eye(3) * np.stack([np.ones(20), np.ones(20), d], -1)[:, None, :]) @ vt
        assert_close(orthonormalize(m), torch.from_numpy(ref), atol=1e-12, rtol=0)

    def test_keeps_rotations_and_leading_shape(self):
        R = scipy_rotations(12, 2).reshape(3, 4, 3, 3)
        out = orthonormalize(R)
        assert out.shape == (3, 4, 3, 3)
        assert_close(out, R, atol=1e-14, rtol=0)

    def test_real_bop_ground_truth(self, shared_data):
        gt = json.loads((shared_data / "lmo" / "test" / "000002" / "scene_gt.json").read_text())
        R = torch.tensor([o["cam_R_m2c"] for objs in gt.values() for o in objs], dtype=F64).reshape(-1, 3, 3)
        assert (torch.linalg.det(R) - 1).abs().max() > 1e-3  # the data's own rounding
        out = orthonormalize(R)
        assert_close(out.mT @ out, torch.eye(3, dtype=F64).expand_as(out), atol=1e-14, rtol=0)
        assert_close(torch.linalg.det(out), torch.ones(len(R), dtype=F64))
        assert (out - R).abs().max() < 0.02

    def test_reflection_and_zero_matrix(self):
        m = torch.stack([torch.diag(torch.tensor([1.0, 2.0, -3.0], dtype=F64)), torch.zeros(3, 3, dtype=F64)])
        out = orthonormalize(m)
        # polar factor diag(1, 1, -1) has det -1: the sign of the smallest singular value (|1|) flips
        assert_close(out[0], torch.diag(torch.tensor([-1.0, 1.0, -1.0], dtype=F64)))
        assert_close(out[1], torch.eye(3, dtype=F64))

    def test_gradcheck_including_repeated_singular_values(self):
        m = torch.randn(2, 3, 3, generator=gen(3), dtype=F64)
        assert gradcheck(orthonormalize, (m.requires_grad_(),))
        R = scipy_rotations(1, 4)  # s1 = s2 = s3 = 1: torch.linalg.svd's backward is NaN here
        assert gradcheck(orthonormalize, (R.requires_grad_(),))

    def test_bad_input(self):
        with pytest.raises(ValueError, match=r"R: expected shape \(\.\.\., 3, 3\), got \(3, 4\)"):
            orthonormalize(torch.zeros(3, 4))
        with pytest.raises(TypeError, match="R: expected dtype float32 or float64, got int64"):
            orthonormalize(torch.zeros(3, 3, dtype=torch.long))
        with pytest.raises(ValueError, match="R: expected finite values"):
            orthonormalize(torch.full((3, 3), float("nan")))

    def test_empty(self):
        assert orthonormalize(torch.zeros(0, 3, 3)).shape == (0, 3, 3)


class TestRotationAngle:
    def test_matches_scipy(self):
        R1, R2 = scipy_rotations(50, 5), scipy_rotations(50, 6)
        ref = (Rotation.from_matrix(R1.numpy()).inv() * Rotation.from_matrix(R2.numpy())).magnitude()
        assert_close(rotation_angle(R1, R2), torch.from_numpy(ref), atol=1e-13, rtol=0)

    @pytest.mark.parametrize("angle", [0.0, 1e-10, 1e-6, 1.0, math.pi - 1e-6, math.pi - 1e-10, math.pi])
    def test_accurate_near_zero_and_pi(self, angle):
        R1 = scipy_rotations(1, 7)[0]
        R2 = R1 @ torch.from_numpy(Rotation.from_rotvec(rotvec_with_angle(angle, 8).numpy()).as_matrix())
        tol = 1e-15 if angle < 1e-5 else 1e-9
        assert abs(rotation_angle(R1, R2).item() - angle) <= tol

    def test_broadcasts_and_matches_the_papers_loss(self):
        R1, R2 = scipy_rotations(1, 9), scipy_rotations(6, 10)
        theta = rotation_angle(R1, R2)
        assert theta.shape == (6,)
        loss = torch.arcsin(torch.linalg.matrix_norm(R2 - R1) / (2 * math.sqrt(2)))
        assert_close(loss, theta / 2)

    def test_gradcheck_and_finite_gradient_at_zero(self):
        R1, R2 = scipy_rotations(3, 11), scipy_rotations(3, 12)
        assert gradcheck(rotation_angle, (R1.requires_grad_(), R2.requires_grad_()))
        R = scipy_rotations(1, 13).requires_grad_()
        rotation_angle(R, R.detach()).sum().backward()
        assert torch.isfinite(R.grad).all()

    def test_bad_input(self):
        with pytest.raises(TypeError, match="R2: expected dtype float64 .that of R1., got float32"):
            rotation_angle(torch.eye(3, dtype=F64), torch.eye(3))
        with pytest.raises(ValueError, match=r"R2: expected shape \(\.\.\., 3, 3\), got \(3,\)"):
            rotation_angle(torch.eye(3), torch.zeros(3))


class TestAxisAngle:
    def test_matches_scipy_both_ways(self):
        omega = torch.from_numpy(Rotation.random(100, random_state=14).as_rotvec())
        R = torch.from_numpy(Rotation.from_rotvec(omega.numpy()).as_matrix())
        assert_close(axis_angle_to_matrix(omega), R, atol=1e-14, rtol=0)
        assert_close(matrix_to_axis_angle(R), omega, atol=1e-12, rtol=0)

    @pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-7, 1e-3, 0.5, 2.0, 3.0, math.pi - 1e-7, math.pi - 1e-12])
    @pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
    def test_round_trip_over_the_angle_range(self, angle, dtype):
        omega = rotvec_with_angle(angle, 15)
        R = torch.from_numpy(Rotation.from_rotvec(omega.numpy()).as_matrix())
        assert_close(
            axis_angle_to_matrix(omega.to(dtype)).double(), R, atol=1e-6 if dtype == torch.float32 else 1e-14, rtol=0
        )
        back = matrix_to_axis_angle(R.to(dtype)).double()
        tol = 1e-5 if dtype == torch.float32 else 1e-7 if angle > 3 else 1e-13
        # near pi, omega and -omega are the same rotation
        assert min((back - omega).abs().max(), (back + omega).abs().max()) <= tol

    def test_leading_shapes(self):
        omega = torch.randn(2, 5, 3, generator=gen(16), dtype=F64)
        R = axis_angle_to_matrix(omega)
        assert R.shape == (2, 5, 3, 3)
        assert matrix_to_axis_angle(R).shape == (2, 5, 3)

    def test_gradcheck_including_zero_and_large_angles(self):
        omega = torch.stack(
            [
                torch.zeros(3, dtype=F64),
                rotvec_with_angle(1e-4, 17),
                rotvec_with_angle(1.0, 18),
                rotvec_with_angle(2.8, 19),
            ]
        )
        assert gradcheck(axis_angle_to_matrix, (omega.requires_grad_(),))
        R = axis_angle_to_matrix(omega.detach()[1:])
        assert gradcheck(lambda m: matrix_to_axis_angle(orthonormalize(m)), (R.requires_grad_(),))

    def test_finite_gradient_at_identity(self):
        R = torch.eye(3, dtype=F64, requires_grad=True)
        matrix_to_axis_angle(R).sum().backward()
        assert torch.isfinite(R.grad).all()

    def test_bad_input(self):
        with pytest.raises(ValueError, match=r"omega: expected shape \(\.\.\., 3\), got \(2, 2\)"):
            axis_angle_to_matrix(torch.zeros(2, 2))
        with pytest.raises(ValueError, match="omega: expected finite values"):
            axis_angle_to_matrix(torch.tensor([float("inf"), 0.0, 0.0]))
        with pytest.raises(ValueError, match=r"R: expected shape \(\.\.\., 3, 3\), got \(9,\)"):
            matrix_to_axis_angle(torch.zeros(9))


class TestRandomRotations:
    def test_are_rotations_and_reproducible(self):
        R = random_rotations(200, gen(20), dtype=F64)
        assert R.shape == (200, 3, 3) and R.dtype == F64
        assert_close(R.mT @ R, torch.eye(3, dtype=F64).expand_as(R), atol=1e-14, rtol=0)
        assert_close(torch.linalg.det(R), torch.ones(200, dtype=F64))
        assert torch.equal(R, random_rotations(200, gen(20), dtype=F64))
        assert random_rotations(3).dtype == torch.float32

    def test_uniform_on_so3(self):
        R = random_rotations(4000, gen(21), dtype=F64)
        theta = rotation_angle(torch.eye(3, dtype=F64), R).numpy()
        # Haar measure: the angle has density (1 - cos t) / pi, CDF (t - sin t) / pi
        assert stats.kstest(theta, lambda t: (t - np.sin(t)) / np.pi).pvalue > 1e-3
        # and E[R] = 0 (every column direction is uniform on the sphere)
        assert R.mean(0).abs().max() < 0.05

    def test_empty_and_bad_input(self):
        assert random_rotations(0).shape == (0, 3, 3)
        with pytest.raises(ValueError, match="n: expected an integer >= 0, got -1"):
            random_rotations(-1)
        with pytest.raises(TypeError, match="dtype: expected float32 or float64, got int64"):
            random_rotations(2, dtype=torch.long)
        with pytest.raises(TypeError, match="generator: expected a torch.Generator or None, got int"):
            random_rotations(2, 0)


class TestOrthonormalizeKernel:
    def test_cpu_kernel_equals_the_torch_path(self):
        from pymeshpose.ops.procrustes import _special_polar

        m = torch.randn(30, 3, 3, generator=gen(5), dtype=F64)
        m[0] = 0
        m[1] = torch.diag(torch.tensor([1.0, 2.0, -3.0], dtype=F64))
        with torch.no_grad():
            fast = orthonormalize(m)
        assert_close(fast, _special_polar(m), atol=1e-12, rtol=0)
        fast32 = orthonormalize(m.float())
        assert fast32.dtype == torch.float32
        assert_close(fast32, _special_polar(m.float()), atol=1e-6, rtol=0)
        assert orthonormalize(m.reshape(5, 6, 3, 3)).shape == (5, 6, 3, 3)

    def test_gradient_takes_the_differentiable_path(self):
        m = torch.randn(2, 3, 3, generator=gen(6), dtype=F64, requires_grad=True)
        out = orthonormalize(m)
        assert out.requires_grad
        with torch.no_grad():
            assert not orthonormalize(m).requires_grad


class TestRotation6d:
    def test_against_qr(self):
        # independent reference: the QR factorisation of [a1 a2] gives the same two orthonormal
        # columns up to sign (numpy's Householder QR), the third is their cross product
        x = torch.randn(20, 6, generator=gen(4), dtype=F64)
        R = rotation_6d_to_matrix(x)
        a = np.stack([x[:, :3].numpy(), x[:, 3:].numpy()], axis=-1)  # (20, 3, 2)
        for i in range(20):
            q, r = np.linalg.qr(a[i])
            q = q * np.sign(np.diag(r))
            ref = np.concatenate([q, np.cross(q[:, 0], q[:, 1])[:, None]], axis=1)
            np.testing.assert_allclose(R[i].numpy(), ref, atol=1e-12)

    def test_is_a_rotation_and_round_trips(self):
        x = torch.randn(3, 4, 6, generator=gen(5), dtype=F64)
        R = rotation_6d_to_matrix(x)
        assert R.shape == (3, 4, 3, 3)
        assert_close(R @ R.mT, torch.eye(3, dtype=F64).expand(3, 4, 3, 3), atol=1e-12, rtol=0)
        assert_close(torch.linalg.det(R), torch.ones(3, 4, dtype=F64))
        Q = scipy_rotations(10, 6)
        assert_close(rotation_6d_to_matrix(matrix_to_rotation_6d(Q)), Q)
        # scale and the part of a2 along a1 do not matter
        y = matrix_to_rotation_6d(Q)
        y2 = torch.cat([3.0 * y[:, :3], 0.5 * y[:, 3:] + 2.0 * y[:, :3]], dim=-1)
        assert_close(rotation_6d_to_matrix(y2), Q)

    def test_float32_and_gradcheck(self):
        assert rotation_6d_to_matrix(torch.randn(2, 6)).dtype == torch.float32
        x = torch.randn(3, 6, generator=gen(7), dtype=F64, requires_grad=True)
        assert gradcheck(rotation_6d_to_matrix, (x,))

    def test_bad_input(self):
        with pytest.raises(ValueError, match=r"x: expected shape \(\.\.\., 6\)"):
            rotation_6d_to_matrix(torch.zeros(2, 5))
        with pytest.raises(ValueError, match="x"):
            rotation_6d_to_matrix(torch.full((6,), float("nan")))
        with pytest.raises(TypeError, match="x"):
            rotation_6d_to_matrix(torch.zeros(6, dtype=torch.int64))
        with pytest.raises(ValueError, match=r"R: expected shape"):
            matrix_to_rotation_6d(torch.zeros(3, 4))
