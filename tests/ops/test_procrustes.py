from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.autograd import gradcheck
from torch.testing import assert_close

import pymeshpose
from pymeshpose import _core
from pymeshpose.geometry import random_rotations
from pymeshpose.ops import procrustes
from pymeshpose.ops.procrustes import _procrustes_torch

PATHS = {"core": procrustes, "torch": _procrustes_torch}
F64 = torch.float64


def numpy_kabsch(src: np.ndarray, dst: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """Independent reference: weighted Kabsch with np.linalg.svd on one item (N, 3)."""
    w = np.ones(len(src)) if w is None else w
    x = src - (w[:, None] * src).sum(0) / w.sum()
    y = dst - (w[:, None] * dst).sum(0) / w.sum()
    h = (w[:, None] * x).T @ y  # sum w x y^T
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    return vt.T @ np.diag([1.0, 1.0, d]) @ u.T


def torch_svd_kabsch(src, dst):
    """Kabsch through torch.linalg.svd autograd: the formulation whose gradient we improve on."""
    x = src - src.mean(-2, keepdim=True)
    y = dst - dst.mean(-2, keepdim=True)
    u, _, vh = torch.linalg.svd(y.mT @ x)
    d = torch.sign(torch.linalg.det(u @ vh))
    ones = torch.ones_like(d)
    return u @ torch.diag_embed(torch.stack([ones, ones, d], -1)) @ vh


def gen(seed):
    return torch.Generator().manual_seed(seed)


def noisy_pair(b, n, seed, dtype=F64, reflect=False):
    g = gen(seed)
    src = torch.randn(b, n, 3, generator=g, dtype=dtype) * 50
    R = random_rotations(b, g, dtype=dtype)
    dst = src @ R.mT + torch.randn(b, 1, 3, generator=g, dtype=dtype) * 500
    if reflect:
        dst = dst * torch.tensor([1.0, 1.0, -1.0], dtype=dtype)
    return src, dst + torch.randn(b, n, 3, generator=g, dtype=dtype) * 5


# Degenerate-looking but differentiable configurations (all sums s'_i + s'_j > 0).
CUBE = torch.tensor([[i, j, k] for i in (-1.0, 1.0) for j in (-1.0, 1.0) for k in (-1.0, 1.0)], dtype=F64) * 10
TETRA = torch.tensor([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=F64) * 10
SQUARE = torch.tensor([[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]], dtype=F64) * 10
GENERIC = torch.randn(12, 3, generator=gen(3), dtype=F64) * 10
PLANAR = GENERIC * torch.tensor([1.0, 1.0, 0.0], dtype=F64)
ROT = random_rotations(1, gen(4), dtype=F64)[0]
DEGENERATE = {
    "identical": (GENERIC, GENERIC),
    "isotropic cube (s1 = s2 = s3)": (CUBE, CUBE),
    "rotated tetrahedron (s1 = s2 = s3)": (TETRA, TETRA @ ROT.mT + 7),
    "planar (s3 = 0)": (PLANAR, PLANAR @ ROT.mT),
    "square (s1 = s2, s3 = 0)": (SQUARE, SQUARE @ ROT.mT - 3),
    "reflection (d = -1)": (GENERIC, GENERIC * torch.tensor([1.0, -1.0, 1.0], dtype=F64)),
}


@pytest.mark.parametrize("path", PATHS)
class TestProcrustes:
    def test_matches_numpy_kabsch(self, path):
        src, dst = noisy_pair(5, 40, 0)
        w = torch.rand(5, 40, generator=gen(1), dtype=F64)
        for weights in (None, w):
            R = PATHS[path](src, dst, weights)
            for b in range(5):
                ref = numpy_kabsch(src[b].numpy(), dst[b].numpy(), None if weights is None else w[b].numpy())
                assert_close(R[b], torch.from_numpy(ref), atol=1e-12, rtol=0)

    def test_reflection_gives_proper_rotation(self, path):
        src, dst = noisy_pair(4, 30, 2, reflect=True)
        R = PATHS[path](src, dst)
        assert_close(torch.linalg.det(R), torch.ones(4, dtype=F64))
        for b in range(4):
            assert_close(R[b], torch.from_numpy(numpy_kabsch(src[b].numpy(), dst[b].numpy())), atol=1e-12, rtol=0)

    @pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
    def test_recovers_rotation_under_any_translation(self, path, dtype):
        g = gen(5)
        X = torch.randn(6, 100, 3, generator=g, dtype=dtype) * 40
        R = random_rotations(6, g, dtype=dtype)
        t = torch.randn(6, 1, 3, generator=g, dtype=dtype) * 1000
        out = PATHS[path](X, X @ R.mT + t)
        assert out.dtype == dtype
        assert_close(out, R, atol=1e-5 if dtype == torch.float32 else 1e-12, rtol=0)

    def test_weights_equal_duplicated_points(self, path):
        src, dst = noisy_pair(1, 20, 6)
        counts = torch.randint(0, 4, (20,), generator=gen(7))
        counts[:3] = 1  # keep >= 3 distinct points
        R_w = PATHS[path](src[0], dst[0], counts.to(F64))
        R_dup = PATHS[path](src[0].repeat_interleave(counts, 0), dst[0].repeat_interleave(counts, 0))
        assert_close(R_w, R_dup, atol=1e-12, rtol=0)

    def test_shared_weights_and_unbatched_input(self, path):
        src, dst = noisy_pair(3, 25, 8)
        w = torch.rand(25, generator=gen(9), dtype=F64)
        batched = PATHS[path](src, dst, w)
        for b in range(3):
            single = PATHS[path](src[b], dst[b], w)
            assert single.shape == (3, 3)
            assert_close(batched[b], single, atol=1e-13, rtol=0)

    def test_gradcheck_generic(self, path):
        src, dst = noisy_pair(3, 9, 10)
        src, dst = src / 50, dst / 50
        w = torch.rand(3, 9, generator=gen(11), dtype=F64) + 0.1
        args = (src.requires_grad_(), dst.requires_grad_(), w.requires_grad_())
        assert gradcheck(PATHS[path], args, fast_mode=True)
        small = (
            src[:2, :4].detach().requires_grad_(),
            dst[:2, :4].detach().requires_grad_(),
            w[:2, :4].detach().requires_grad_(),
        )
        assert gradcheck(PATHS[path], small)  # full Jacobian on a small input
        assert gradcheck(PATHS[path], small[:2])

    def test_gradcheck_reflection_weighted(self, path):
        src, dst = noisy_pair(2, 8, 12, reflect=True)
        src, dst = src / 50, dst / 50
        w = torch.rand(2, 8, generator=gen(13), dtype=F64) + 0.1
        assert gradcheck(PATHS[path], (src.requires_grad_(), dst.requires_grad_(), w.requires_grad_()), fast_mode=True)

    @pytest.mark.parametrize("case", DEGENERATE)
    def test_degenerate_configurations_have_exact_finite_gradients(self, path, case):
        src, dst = (p.clone() / 10 for p in DEGENERATE[case])
        w = torch.linspace(0.5, 1.5, len(src), dtype=F64)
        R = PATHS[path](src, dst)
        assert_close(R, torch.from_numpy(numpy_kabsch(src.numpy(), dst.numpy())), atol=1e-12, rtol=0)
        # finite differences agree with the analytic gradient: the rotation is smooth here
        assert gradcheck(PATHS[path], (src.requires_grad_(), dst.requires_grad_()), atol=1e-6, fast_mode=True)
        assert gradcheck(PATHS[path], (src, dst, w.requires_grad_()), atol=1e-6, fast_mode=True)

    def test_empty_batch(self, path):
        src = torch.zeros(0, 5, 3, dtype=F64, requires_grad=True)
        R = PATHS[path](src, torch.zeros(0, 5, 3, dtype=F64))
        assert R.shape == (0, 3, 3)
        R.sum().backward()
        assert src.grad.shape == (0, 5, 3)

    def test_coincident_points_and_zero_weights_give_identity(self, path):
        p = torch.full((2, 6, 3), 123.4, dtype=F64)
        q = torch.randn(2, 6, 3, generator=gen(14), dtype=F64)
        w = torch.ones(2, 6, dtype=F64)
        w[1] = 0
        src, dst = p.clone(), q.clone()
        src[1] = q[1]  # item 1: generic points but zero total weight
        src.requires_grad_()
        dst.requires_grad_()
        w.requires_grad_()
        R = PATHS[path](src, dst, w)
        assert_close(R, torch.eye(3, dtype=F64).expand(2, 3, 3), atol=0, rtol=0)
        (R * torch.randn(2, 3, 3, generator=gen(15), dtype=F64)).sum().backward()
        for grad in (src.grad, dst.grad, w.grad):
            assert_close(grad, torch.zeros_like(grad), atol=0, rtol=0)

    def test_collinear_points_give_a_minimiser_with_finite_gradient(self, path):
        line = torch.linspace(-1, 1, 7, dtype=F64)[:, None] * torch.tensor([1.0, 2.0, 3.0], dtype=F64)
        R_true = random_rotations(1, gen(16), dtype=F64)[0]
        src = line.clone().requires_grad_()
        dst = (line @ R_true.mT).requires_grad_()
        R = PATHS[path](src, dst)
        assert_close(torch.linalg.det(R), torch.tensor(1.0, dtype=F64))
        assert_close(src.detach() @ R.detach().mT, dst.detach(), atol=1e-12, rtol=0)
        R.sum().backward()
        assert torch.isfinite(src.grad).all() and torch.isfinite(dst.grad).all()

    def test_non_unique_reflection_gives_a_minimiser_with_finite_gradient(self, path):
        # M = -c R: d = -1 and s' = (c, c, -c), so s'_2 + s'_3 = 0 and the damping applies
        src = (CUBE @ ROT.mT).clone().requires_grad_()
        dst = (-CUBE + 1).requires_grad_()
        R = PATHS[path](src, dst)
        ref = torch.from_numpy(numpy_kabsch(src.detach().numpy(), dst.detach().numpy()))
        x = src.detach() - src.detach().mean(0)
        y = dst.detach() - dst.detach().mean(0)
        assert_close(((x @ R.detach().mT - y) ** 2).sum(), ((x @ ref.mT - y) ** 2).sum())
        assert_close(torch.linalg.det(R), torch.tensor(1.0, dtype=F64))
        R.sum().backward()
        assert torch.isfinite(src.grad).all() and torch.isfinite(dst.grad).all()

    def test_bad_input(self, path):
        fn = PATHS[path]
        x = torch.randn(2, 5, 3, dtype=F64)
        with pytest.raises(TypeError, match="src: expected a torch.Tensor"):
            fn(x.numpy(), x)
        with pytest.raises(TypeError, match="src: expected dtype float32 or float64, got int64"):
            fn(x.long(), x.long())
        with pytest.raises(TypeError, match="dst: expected dtype float64 .that of src., got float32"):
            fn(x, x.float())
        with pytest.raises(ValueError, match=r"src: expected shape \(B, N, 3\), got \(2, 5, 4\)"):
            fn(torch.zeros(2, 5, 4, dtype=F64), x)
        with pytest.raises(ValueError, match=r"src: expected shape \(N, 3\), got \(5, 2\)"):
            fn(torch.zeros(5, 2, dtype=F64), x)
        with pytest.raises(ValueError, match=r"dst: expected shape \(2, 5, 3\) \(that of src\), got \(2, 6, 3\)"):
            fn(x, torch.zeros(2, 6, 3, dtype=F64))
        with pytest.raises(ValueError, match="src: expected N >= 3 points .*got N = 2"):
            fn(x[:, :2], x[:, :2])
        bad = x.clone()
        bad[1, 2, 0] = float("nan")
        with pytest.raises(ValueError, match="dst: expected finite values"):
            fn(x, bad)
        with pytest.raises(ValueError, match="src: expected finite values"):
            fn(bad * float("inf"), x)
        with pytest.raises(ValueError, match="weights: expected values >= 0"):
            fn(x, x, -torch.ones(2, 5, dtype=F64))
        with pytest.raises(ValueError, match=r"weights: expected shape \(2, 5\), got \(3, 5\)"):
            fn(x, x, torch.ones(3, 5, dtype=F64))
        with pytest.raises(ValueError, match=r"weights: expected shape \(5,\), got \(4,\)"):
            fn(x, x, torch.ones(4, dtype=F64))
        with pytest.raises(TypeError, match="weights: expected dtype float64 .that of src., got float32"):
            fn(x, x, torch.ones(2, 5))
        with pytest.raises(ValueError, match="weights: expected finite values"):
            fn(x, x, torch.full((2, 5), float("inf"), dtype=F64))


def test_core_equals_torch_path_values_and_gradients():
    for dtype, tol in ((torch.float64, 1e-12), (torch.float32, 2e-5)):
        src, dst = noisy_pair(16, 50, 20, dtype=dtype)
        src[:4] = dst[:4] * torch.tensor([1.0, -1.0, 1.0], dtype=dtype)  # reflections
        w = torch.rand(16, 50, generator=gen(21), dtype=dtype)
        G = torch.randn(16, 3, 3, generator=gen(22), dtype=dtype)
        results = []
        for fn in PATHS.values():
            args = [a.clone().requires_grad_() for a in (src, dst, w)]
            R = fn(*args)
            (R * G).sum().backward()
            results.append([R] + [a.grad for a in args])
        for ours, theirs in zip(*results):
            scale = float(theirs.detach().abs().max())
            assert_close(ours, theirs, atol=tol * scale, rtol=0)


def test_float32_matches_float64():
    src, dst = noisy_pair(8, 200, 23)
    R64 = procrustes(src, dst)
    R32 = procrustes(src.float(), dst.float())
    assert R32.dtype == torch.float32
    assert_close(R32.double(), R64, atol=1e-6, rtol=0)


def test_batched_equals_per_item_across_thread_counts():
    src, dst = noisy_pair(9, 30, 24)
    w = torch.rand(9, 30, generator=gen(25), dtype=F64)
    before = pymeshpose.get_num_threads()
    try:
        outs = []
        for threads in (1, 2):
            pymeshpose.set_num_threads(threads)
            outs.append(procrustes(src, dst, w))
    finally:
        pymeshpose.set_num_threads(before)
    assert torch.equal(outs[0], outs[1])
    for b in range(9):
        assert torch.equal(outs[0][b], procrustes(src[b], dst[b], w[b]))


def test_torch_svd_autograd_is_not_finite_where_ours_is():
    """Documented contrast: repeated singular values make torch.linalg.svd's backward divide by
    s_i^2 - s_j^2 = 0; our backward only divides by s'_i + s'_j > 0."""
    for src, dst in ((CUBE, CUBE), (TETRA, TETRA), (SQUARE, SQUARE)):
        G = torch.randn(3, 3, generator=gen(26), dtype=F64)
        a = src.clone().requires_grad_()
        (torch_svd_kabsch(a, dst) * G).sum().backward()
        assert not torch.isfinite(a.grad).all()
        for fn in PATHS.values():
            b = src.clone().requires_grad_()
            (fn(b, dst) * G).sum().backward()
            assert torch.isfinite(b.grad).all()


def test_gradient_matches_torch_svd_autograd_where_that_is_defined():
    src, dst = noisy_pair(4, 20, 27)
    G = torch.randn(4, 3, 3, generator=gen(28), dtype=F64)
    grads = []
    for fn in (procrustes, torch_svd_kabsch):
        a = src.clone().requires_grad_()
        (fn(a, dst) * G).sum().backward()
        grads.append(a.grad)
    assert_close(grads[0], grads[1], atol=1e-12, rtol=1e-9)


def test_core_entry_points_validate_shapes():
    x = np.zeros((2, 5, 3))
    rot, aux = np.zeros((2, 3, 3)), np.zeros((2, 28))
    empty = np.zeros(0)
    with pytest.raises(ValueError, match=r"dst: expected shape \(2, 5, 3\), got \(2, 4, 3\)"):
        _core.procrustes_forward(x, np.zeros((2, 4, 3)), empty, rot, aux)
    with pytest.raises(ValueError, match=r"weights: expected shape \(2, 5\)"):
        _core.procrustes_forward(x, x, np.zeros((2, 4)), rot, aux)
    with pytest.raises(ValueError, match=r"aux: expected shape \(2, 28\)"):
        _core.procrustes_forward(x, x, empty, rot, np.zeros((2, 27)))
    with pytest.raises(ValueError, match=r"grad_src: expected shape \(2, 5, 3\)"):
        _core.procrustes_backward(x, x, empty, aux, rot, np.zeros((1, 5, 3)), empty, empty)
    with pytest.raises(ValueError, match="grad_weights: expected shape .0,. when weights is .0,."):
        _core.procrustes_backward(x, x, empty, aux, rot, empty, empty, np.zeros((2, 5)))
    with pytest.raises(TypeError):  # no silent float32 -> float64 conversion
        _core.procrustes_forward(x.astype(np.float32), x, empty, rot, aux)


@pytest.mark.parametrize("n", [3, 4, 5, 7, 64, 67, 130, 259])
def test_float32_kernel_matches_float64_for_every_block_and_tail_length(n):
    # the float32 kernel runs 4-point vector steps in 64-point blocks plus a scalar tail
    src, dst = noisy_pair(3, n, 30 + n)
    w = torch.rand(3, n, generator=gen(31), dtype=F64)
    for weights in (None, w):
        R64 = procrustes(
            src.float().double(), dst.float().double(), None if weights is None else weights.float().double()
        )
        R32 = procrustes(src.float(), dst.float(), None if weights is None else weights.float())
        assert_close(R32.double(), R64, atol=2e-6, rtol=0)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("index", [0, 5, 66])
def test_kernel_detects_bad_values_at_any_position(dtype, index):
    src, dst = noisy_pair(2, 67, 32, dtype=dtype)
    w = torch.ones(2, 67, dtype=dtype)
    for name, tensor, value in (("src", src, float("nan")), ("dst", dst, float("inf")), ("weights", w, float("nan"))):
        bad = tensor.clone()
        bad[1, index] = value
        args = {"src": src, "dst": dst, "weights": w, name: bad}
        with pytest.raises(ValueError, match=f"{name}: expected finite values"):
            procrustes(**args)
    bad = w.clone()
    bad[1, index] = -0.5
    with pytest.raises(ValueError, match="weights: expected values >= 0"):
        procrustes(src, dst, bad)


@pytest.mark.parametrize("dtype, scale, fits", [(torch.float32, 3e19, 3e16), (torch.float64, 1e160, 1e150)])
def test_finite_points_whose_products_overflow_get_their_own_error(dtype, scale, fits):
    # every value finite: not "expected finite values", which would send the user looking for a NaN
    src, dst = noisy_pair(2, 50, 33, dtype=dtype)
    name = str(dtype).replace("torch.", "")
    with pytest.raises(ValueError, match=f"src, dst: expected values whose products fit in {name}, got finite values"):
        procrustes(src * scale, dst * scale)
    R = procrustes(src * fits, dst * fits)
    assert_close(R, procrustes(src, dst), atol=1e-4 if dtype == torch.float32 else 1e-10, rtol=0)


@pytest.mark.parametrize("n", [3, 4, 5, 8, 67])
def test_float32_kernels_match_float64_in_both_simd_paths(n, simd):
    """The float32 forward (4-point vector steps) and backward (a vector step per point, the last
    point scalar) against float64 on the same inputs, for each set of gradients the backward writes,
    with the AVX2/FMA copies of the loops and with the baseline ones."""
    src, dst = noisy_pair(3, n, 40 + n)
    src, dst = src.float().double(), dst.float().double()
    w = torch.rand(3, n, generator=gen(41), dtype=F64).float().double()
    G = torch.randn(3, 3, 3, generator=gen(42), dtype=F64).float().double()
    for weights, grads in ((None, "sd"), (None, "s"), (None, "d"), (w, "sd"), (w, "s"), (w, "sdw"), (w, "w")):
        results = []
        for dtype in (torch.float32, F64):
            args = [
                src.to(dtype).clone(),
                dst.to(dtype).clone(),
                None if weights is None else weights.to(dtype).clone(),
            ]
            for i, key in enumerate("sdw"):
                if key in grads:
                    args[i].requires_grad_()
            R = procrustes(*args)
            (R * G.to(dtype)).sum().backward()
            results.append([R] + [args[i].grad for i, key in enumerate("sdw") if key in grads])
        for a, b in zip(*results):
            # float32 rounding, amplified by 1 / (s_i + s_j) for the few-point sets
            assert_close(a.double(), b, atol=5e-5 * float(b.detach().abs().max()), rtol=0)


def test_float32_simd_equals_baseline():
    if not _core._allow_simd(True):
        pytest.skip("this CPU has no AVX2 + FMA")
    src, dst = noisy_pair(4, 203, 43, dtype=torch.float32)
    w = torch.rand(4, 203, generator=gen(44))
    G = torch.randn(4, 3, 3, generator=gen(45))
    runs = []
    try:
        for allow in (True, False):
            _core._allow_simd(allow)
            for weights in (None, w):
                a, b = src.clone().requires_grad_(), dst.clone().requires_grad_()
                R = procrustes(a, b, weights)
                (R * G).sum().backward()
                runs.append((R, a.grad, b.grad))
    finally:
        _core._allow_simd(True)
    half = len(runs) // 2
    for fused, plain in zip(runs[:half], runs[half:]):
        for x, y in zip(fused, plain):
            assert_close(x, y, rtol=1e-5, atol=1e-5 * float(y.detach().abs().max()))


@pytest.mark.parametrize("modified", ["src", "dst"])
def test_an_input_modified_in_place_before_backward_is_refused(modified):
    # The backward reads the inputs through numpy views kept from the forward; autograd's version
    # check (saved_tensors) still refuses a backward through inputs changed since.
    g = torch.Generator().manual_seed(3)
    src = torch.randn(2, 20, 3, generator=g, dtype=torch.float64).requires_grad_()
    dst = torch.randn(2, 20, 3, generator=g, dtype=torch.float64).requires_grad_()
    a, b = src * 1.0, dst * 1.0  # non-leaf inputs, which may be modified in place
    rot = procrustes(a, b)
    with torch.no_grad():
        {"src": a, "dst": b}[modified].add_(1.0)
    with pytest.raises(RuntimeError, match="modified by an inplace operation"):
        rot.sum().backward()


def test_the_fast_entry_equals_the_public_apply_and_defers_under_functorch():
    # procrustes() enters _ProcrustesCore through torch's C apply (ops/procrustes._make_apply_core);
    # the node, the values and the gradients are those of the public Function.apply
    from pymeshpose.ops.procrustes import _ProcrustesCore

    g = torch.Generator().manual_seed(3)
    src = torch.randn(4, 50, 3, dtype=torch.float64, generator=g, requires_grad=True)
    dst = torch.randn(4, 50, 3, dtype=torch.float64, generator=g, requires_grad=True)
    upstream = torch.randn(4, 3, 3, dtype=torch.float64, generator=g)
    fast, public = procrustes(src, dst), _ProcrustesCore.apply(src, dst, None)
    assert type(fast.grad_fn) is type(public.grad_fn)
    assert_close(fast, public, rtol=0, atol=0)
    grads = [torch.autograd.grad(r, (src, dst), upstream) for r in (fast, public)]
    for a, b in zip(*grads):
        assert_close(a, b, rtol=0, atol=0)
    assert gradcheck(procrustes, (src, dst))
    # under a functorch transform it takes the public apply, which explains what is missing
    with pytest.raises(RuntimeError, match="setup_context"):
        torch.func.vmap(procrustes)(src.detach()[None], dst.detach()[None])
