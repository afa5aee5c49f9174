import numpy as np
import pytest
import torch

from pymeshpose.geometry import ego_to_allo, project, random_rotations
from pymeshpose.geometry.lifting import lift_from_mask_box, mask_box_diagonal, projected_box_diagonal

K = torch.tensor([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def _scene(b=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    points = torch.randn(300, 3, generator=g, dtype=torch.float64) * torch.tensor(
        [50.0, 30.0, 20.0], dtype=torch.float64
    )
    R = random_rotations(b, generator=g, dtype=torch.float64)
    t = torch.stack(
        [
            torch.empty(b).uniform_(-150, 150, generator=g),
            torch.empty(b).uniform_(-100, 100, generator=g),
            torch.empty(b).uniform_(400, 1500, generator=g),
        ],
        1,
    ).double()
    return points, R, t


def _numpy_box_diagonal(mask: np.ndarray) -> float:
    rows, cols = np.nonzero(mask)
    if len(rows) == 0:
        return 0.0
    return float(np.hypot(cols.max() - cols.min() + 1, rows.max() - rows.min() + 1))


def test_mask_box_diagonal_matches_numpy():
    rng = np.random.default_rng(0)
    masks = rng.random((6, 17, 23)) ** 8
    masks[2] = 0.0
    got = mask_box_diagonal(torch.from_numpy(masks), threshold=0.5)
    np.testing.assert_allclose(got.numpy(), [_numpy_box_diagonal(m > 0.5) for m in masks])
    assert got[2] == 0
    assert torch.equal(mask_box_diagonal(torch.from_numpy(masks)[:, None]), got)


def _speckled_masks(rng, b, h, w):
    """An object blob (sometimes cut in two), plus a few small specks, as probabilities."""
    masks = np.zeros((b, h, w))
    for k in range(b):
        i0, j0 = rng.integers(2, h // 3), rng.integers(2, w // 3)
        masks[k, i0 : i0 + rng.integers(6, h // 2), j0 : j0 + rng.integers(6, w // 2)] = rng.uniform(0.6, 1.0)
        if rng.random() < 0.4:  # an occluder's stripe through the object
            c = j0 + 3
            masks[k, :, c : c + 2] = 0.0
        for _ in range(rng.integers(0, 5)):
            i, j = rng.integers(0, h - 2), rng.integers(0, w - 2)
            masks[k, i : i + rng.integers(1, 3), j : j + rng.integers(1, 3)] = 0.9
    return masks


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("min_fraction", [0.05, 0.2, 0.5, 1.0])
def test_mask_box_diagonal_without_speckle_matches_opencv_components(dtype, min_fraction):
    # Reference: OpenCV's connected components (drop_speckle), then the plain box.
    from pymeshpose.geometry.lifting import _mask_box_diagonal_torch, drop_speckle

    rng = np.random.default_rng(3)
    masks = _speckled_masks(rng, 40, 37, 45).astype(dtype)
    masks[5] = 0.0
    got = mask_box_diagonal(torch.from_numpy(masks), 0.5, min_fraction)
    ref = _mask_box_diagonal_torch(torch.from_numpy(drop_speckle(masks, 0.5, min_fraction)), 0.5)
    torch.testing.assert_close(got, ref, rtol=0, atol=0)
    assert got[5] == 0
    plain = mask_box_diagonal(torch.from_numpy(masks), 0.5)
    assert (got <= plain).all() and (got < plain).any()  # speckle outside the object widened some boxes


def test_mask_box_diagonal_components_are_8_connected_and_ties_kept():
    m = np.zeros((1, 10, 10))
    m[0, 1, 1] = m[0, 2, 2] = m[0, 3, 3] = 1.0  # one diagonal component of 3 pixels
    m[0, 8, 6:9] = 1.0  # a second one of 3 pixels: a tie, both kept
    got = mask_box_diagonal(torch.from_numpy(m), 0.5, 1.0)
    assert float(got) == pytest.approx(np.hypot(8, 8))
    m[0, 8, 5] = 1.0  # now the second is larger: the first is dropped at min_fraction 1
    assert float(mask_box_diagonal(torch.from_numpy(m), 0.5, 1.0)) == pytest.approx(np.hypot(4, 1))
    assert float(mask_box_diagonal(torch.from_numpy(m), 0.5, 0.75)) == pytest.approx(np.hypot(8, 8))


@pytest.mark.parametrize("bad", [-0.1, 1.5, float("nan"), "0.2"])
def test_mask_box_diagonal_min_fraction_must_be_a_fraction(bad):
    with pytest.raises(ValueError, match="min_fraction: expected a fraction in \\[0, 1\\]"):
        mask_box_diagonal(torch.zeros(1, 4, 4), 0.5, bad)


def test_projected_box_diagonal_matches_numpy():
    points, R, t = _scene()
    got = projected_box_diagonal(points, R, t, K)
    x = np.einsum("bij,nj->bni", R.numpy(), points.numpy()) + t.numpy()[:, None]
    uv = x[..., :2] / x[..., 2:] * np.diag(K.numpy())[:2] + K.numpy()[:2, 2]
    np.testing.assert_allclose(got.numpy(), np.linalg.norm(uv.max(1) - uv.min(1), axis=1))


@pytest.mark.parametrize("reference_distance", [300.0, 1000.0, 5000.0])
def test_recovers_the_pose_from_exact_cues(reference_distance):
    points, R, t = _scene()
    uv = project(torch.zeros(1, 3, dtype=torch.float64), K, R, t)[:, 0]
    R2, t2 = lift_from_mask_box(
        ego_to_allo(R, t),
        uv,
        projected_box_diagonal(points, R, t, K),
        K,
        points,
        reference_distance=reference_distance,
        iterations=6,
    )
    torch.testing.assert_close(R2, R, atol=1e-9, rtol=0)
    torch.testing.assert_close(t2, t, atol=0.05, rtol=0)


def test_one_step_is_the_papers_ratio():
    points, R, t = _scene()
    uv = project(torch.zeros(1, 3, dtype=torch.float64), K, R, t)[:, 0]
    R_a = ego_to_allo(R, t)
    box = projected_box_diagonal(points, R, t, K)
    _, t1 = lift_from_mask_box(R_a, uv, box, K, points, reference_distance=800.0, iterations=1)
    ray = t / t.norm(dim=1, keepdim=True)
    l_ref = projected_box_diagonal(points, R, 800.0 * ray, K)
    torch.testing.assert_close(t1, (800.0 * l_ref / box)[:, None] * ray)


def test_scaled_box_scales_the_distance():
    # a box twice as large (far object) halves the distance, to first order exactly for a far object
    points, R, t = _scene()
    t = t * torch.tensor([1.0, 1.0, 20.0], dtype=torch.float64)
    uv = project(torch.zeros(1, 3, dtype=torch.float64), K, R, t)[:, 0]
    box = projected_box_diagonal(points, R, t, K)
    _, t_far = lift_from_mask_box(ego_to_allo(R, t), uv, box, K, points)
    _, t_near = lift_from_mask_box(ego_to_allo(R, t), uv, 2 * box, K, points)
    torch.testing.assert_close(
        t_near.norm(dim=1) / t_far.norm(dim=1), torch.full((5,), 0.5, dtype=torch.float64), atol=1e-3, rtol=0
    )


def test_gradcheck():
    points, R, t = _scene(b=2)
    uv = project(torch.zeros(1, 3, dtype=torch.float64), K, R, t)[:, 0].requires_grad_()
    box = projected_box_diagonal(points, R, t, K).requires_grad_()
    R_a = ego_to_allo(R, t).requires_grad_()
    torch.autograd.gradcheck(lambda a, u, b: lift_from_mask_box(a, u, b, K, points[:20]), (R_a, uv, box))


def test_empty_mask_gives_a_finite_pose():
    points, R, t = _scene(b=2)
    uv = project(torch.zeros(1, 3, dtype=torch.float64), K, R, t)[:, 0]
    _, t2 = lift_from_mask_box(ego_to_allo(R, t), uv, torch.zeros(2, dtype=torch.float64), K, points)
    assert torch.isfinite(t2).all() and (t2[:, 2] > 0).all()


def test_bad_input():
    points, R, t = _scene(b=2)
    uv = torch.zeros(2, 2, dtype=torch.float64) + 300
    with pytest.raises(ValueError, match=r"box_diagonal: expected shape \(B,\)"):
        lift_from_mask_box(R, uv, torch.ones(2, 1, dtype=torch.float64), K, points)
    with pytest.raises(ValueError, match="iterations: expected an integer >= 1, got 0"):
        lift_from_mask_box(R, uv, torch.ones(2, dtype=torch.float64), K, points, iterations=0)
    with pytest.raises(ValueError, match="reference_distance: expected a distance > 0"):
        lift_from_mask_box(R, uv, torch.ones(2, dtype=torch.float64), K, points, reference_distance=-1.0)
    with pytest.raises(ValueError, match=r"mask: expected shape \(B, H, W\) or \(B, 1, H, W\), got \(4, 4\)"):
        mask_box_diagonal(torch.zeros(4, 4))
    with pytest.raises(TypeError, match="mask: expected dtype"):
        mask_box_diagonal(torch.zeros(1, 4, 4, dtype=torch.int64))


def test_cpu_kernels_equal_the_torch_paths():
    from pymeshpose.geometry.lifting import _lift_from_mask_box_torch, _mask_box_diagonal_torch

    rng = np.random.default_rng(1)
    for dtype in (torch.float32, torch.float64):
        masks = torch.from_numpy(rng.random((5, 16, 21)) ** 6).to(dtype)
        masks[1] = 0
        masks[3, 4, 7] = float("nan")
        assert torch.equal(mask_box_diagonal(masks), _mask_box_diagonal_torch(masks, 0.5))
    assert mask_box_diagonal(torch.zeros(0, 4, 4)).shape == (0,)
    points, R, t = _scene(b=4, seed=2)
    uv = project(torch.zeros(1, 3, dtype=torch.float64), K, R, t)[:, 0]
    R_a = ego_to_allo(R, t)
    box = projected_box_diagonal(points, R, t, K) * torch.tensor([1.0, 0.7, 1.3, 0.0], dtype=torch.float64)
    for k in (K, K.expand(4, 3, 3)):
        got = lift_from_mask_box(R_a, uv, box, k, points, 900.0, 3)
        ref = _lift_from_mask_box_torch(R_a, uv, box, k, points, 900.0, 3)
        torch.testing.assert_close(got[0], ref[0], atol=1e-14, rtol=0)
        torch.testing.assert_close(got[1], ref[1], atol=1e-9, rtol=1e-13)
    got32 = lift_from_mask_box(R_a.float(), uv.float(), box.float(), K.float(), points.float())
    assert got32[1].dtype == torch.float32
    torch.testing.assert_close(got32[1], lift_from_mask_box(R_a, uv, box, K, points)[1].float(), rtol=1e-6, atol=0)
    # a point at or behind the camera has no projection: a NaN distance after one step, and the next
    # step's projection refuses it, on both paths
    eye, centre = torch.eye(3, dtype=torch.float64)[None], K[:2, 2][None]
    near = points + torch.tensor([0.0, 0.0, -2000.0], dtype=torch.float64)
    assert torch.isnan(lift_from_mask_box(eye, centre, box[:1], K, near, iterations=1)[1]).all()
    assert torch.isnan(_lift_from_mask_box_torch(eye, centre, box[:1], K, near, 1000.0, 1)[1]).all()
    for lift in (lift_from_mask_box, lambda *a: _lift_from_mask_box_torch(*a, 1000.0, 2)):
        with pytest.raises(ValueError, match="t: expected finite values"):
            lift(eye, centre, box[:1], K, near)
    empty = lift_from_mask_box(R_a[:0], uv[:0], box[:0], K, points)
    assert empty[0].shape == (0, 3, 3) and empty[1].shape == (0, 3)


def test_cpu_kernel_validates_like_the_torch_path():
    points, R, _ = _scene(b=2)
    uv = torch.zeros(2, 2, dtype=torch.float64) + 300
    box = torch.ones(2, dtype=torch.float64)
    bad = R.clone()
    bad[0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="R_allo: expected finite values"):
        lift_from_mask_box(bad, uv, box, K, points)
    with pytest.raises(ValueError, match="uv: expected finite values"):
        lift_from_mask_box(R, uv * float("inf"), box, K, points)
    with pytest.raises(ValueError, match=r"K: expected a pinhole matrix with last row \(0, 0, 1\)"):
        lift_from_mask_box(R, uv, box, K * 2, points)
    with pytest.raises(ValueError, match=r"K: expected an invertible matrix"):
        lift_from_mask_box(R, uv, box, K * torch.tensor([[0.0], [1.0], [1.0]], dtype=torch.float64), points)
    with pytest.raises(ValueError, match="points: expected finite values"):
        lift_from_mask_box(R, uv, box, K, points * float("nan"))
    with pytest.raises(TypeError, match="expected dtype float64"):
        lift_from_mask_box(R, uv.float(), box, K, points)
    # a gradient to compute takes the differentiable path
    R_a = R.clone().requires_grad_()
    assert lift_from_mask_box(R_a, uv, box, K, points)[1].requires_grad


def test_lift_network_outputs_is_the_three_steps():
    from pymeshpose.geometry import orthonormalize
    from pymeshpose.geometry.lifting import lift_network_outputs

    points, R, t = _scene(b=3, seed=4)
    uv = project(torch.zeros(1, 3, dtype=torch.float64), K, R, t)[:, 0].float()
    R_raw = (ego_to_allo(R, t) + 1e-4 * torch.randn(3, 3, 3, generator=torch.Generator().manual_seed(0))).float()
    rng = np.random.default_rng(3)
    mask = torch.from_numpy(rng.random((3, 1, 20, 30)) ** 4).float()
    with torch.no_grad():
        R_a, R2, t2 = lift_network_outputs(R_raw, uv, mask, K, points, 0.4, 800.0, 2)
    ref_a = orthonormalize(R_raw.double())
    ref = lift_from_mask_box(ref_a, uv.double(), mask_box_diagonal(mask.double(), 0.4), K, points, 800.0, 2)
    assert R_a.dtype == R2.dtype == t2.dtype == torch.float64
    assert torch.equal(R_a, ref_a) and torch.equal(R2, ref[0]) and torch.equal(t2, ref[1])
    # with a gradient to compute, the composition of the public functions (same values)
    grad = lift_network_outputs(R_raw.requires_grad_(), uv, mask, K, points, 0.4, 800.0, 2)
    assert grad[2].requires_grad
    torch.testing.assert_close(grad[2].detach(), t2, atol=1e-9, rtol=1e-12)
    empty = lift_network_outputs(R_raw[:0].detach(), uv[:0], mask[:0], K, points)
    assert [x.shape for x in empty] == [(0, 3, 3), (0, 3, 3), (0, 3)]
    with pytest.raises(ValueError, match="iterations: expected an integer >= 1"):
        lift_network_outputs(R_raw.detach(), uv, mask, K, points, iterations=0)
    with pytest.raises(TypeError, match="mask: expected dtype"):
        lift_network_outputs(R_raw.detach(), uv, mask.long(), K, points)
    with pytest.raises(ValueError, match="R_allo: expected finite values"):
        lift_network_outputs(R_raw.detach() * float("nan"), uv, mask, K, points)
