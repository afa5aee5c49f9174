import numpy as np
import pytest
import torch
import trimesh
from torch.autograd import gradcheck

import pymeshpose
from pymeshpose import _core
from pymeshpose.graph import scaled_laplacian
from pymeshpose.ops import cheb_conv, sparse_mm
from pymeshpose.ops.chebconv import _cheb_conv_torch


def reference(x, lap, weight, bias):
    """Dense Chebyshev recursion, one batch item at a time: y = sum_k T_k(L) x W_k + b."""
    dense = lap.to_dense()
    out = []
    for xb in x:
        t = [xb, dense @ xb]
        while len(t) < weight.shape[0]:
            t.append(2 * dense @ t[-1] - t[-2])
        y = sum(tk @ wk for tk, wk in zip(t, weight))
        out.append(y + bias if bias is not None else y)
    return torch.stack(out)


def sphere_lap(subdivisions, dtype):
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    return scaled_laplacian(m.faces, len(m.vertices), dtype=dtype)


def inputs(v, fin, fout, k, batch=2, dtype=torch.float64, seed=0, grad=False):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(batch, v, fin, generator=g, dtype=dtype)
    w = torch.randn(k, fin, fout, generator=g, dtype=dtype) / fin**0.5
    b = torch.randn(fout, generator=g, dtype=dtype)
    return tuple(t.requires_grad_(grad) for t in (x, w, b))


def nonsymmetric_csr(v, dtype=torch.float64, seed=1):
    g = torch.Generator().manual_seed(seed)
    dense = torch.randn(v, v, generator=g, dtype=dtype) * (torch.rand(v, v, generator=g) < 0.2) / 2
    return dense.to_sparse_csr()


TOL = {torch.float32: dict(rtol=2e-4, atol=2e-4), torch.float64: dict(rtol=1e-10, atol=1e-10)}

# (F_in, F_out): F_out >= F_in runs the input-space form (Z = [T_1 | ... | T_{K-1}] of x), F_out < F_in the
# output-space one (Q = x [W_0 | ... | W_{K-1}], Clenshaw's recurrence; cpp/graph/chebconv.hpp)
INPUT_SPACE, OUTPUT_SPACE = (3, 4), (4, 3)
FORMS = pytest.mark.parametrize("fin, fout", [INPUT_SPACE, OUTPUT_SPACE], ids=["input_space", "output_space"])


class TestChebConv:
    @pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
    @pytest.mark.parametrize("k", [1, 2, 3, 6])
    @pytest.mark.parametrize("fin, fout", [(19, 37), (37, 19), (19, 3)], ids=["input_space", "output_space", "3_out"])
    @pytest.mark.parametrize("batch", [1, 3])
    def test_matches_dense_reference(self, dtype, k, fin, fout, batch, simd):
        lap = sphere_lap(3, dtype)
        # odd sizes cover the kernels' tails, and grad_W's register strips that straddle the T_0 block
        # (read from x, or grad_y in output space) and the T_1.. blocks (read from Z, or S); batch 3
        # folds the batch into the output-space recursions' rows (3 * 3 = 9 and 3 * 19 = 57 wide)
        x, w, b = inputs(lap.shape[0], fin, fout, k, batch=batch, dtype=dtype, grad=True)
        ref = reference(x, lap, w, b)
        y = cheb_conv(x, lap, w, b)
        torch.testing.assert_close(y, ref, **TOL[dtype])
        torch.testing.assert_close(_cheb_conv_torch(x, lap, w, b), ref, **TOL[dtype])
        g = torch.randn_like(y)
        for a, r in zip(torch.autograd.grad(y, (x, w, b), g), torch.autograd.grad(ref, (x, w, b), g)):
            torch.testing.assert_close(a, r, **TOL[dtype])

    @pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
    @FORMS
    def test_bitwise_the_same_at_any_thread_count(self, dtype, fin, fout):
        # grad_W and grad_b sum over rows in fixed blocks, not per thread: 1, 2 and 3 threads (and a
        # concurrent call that gets another team size) give the same bits
        lap = sphere_lap(3, dtype)
        x, w, b = inputs(lap.shape[0], 16 * fin, 16 * fout, 3, batch=3, dtype=dtype, grad=True)
        g = torch.randn(3, lap.shape[0], 16 * fout, dtype=dtype, generator=torch.Generator().manual_seed(5))
        threads = pymeshpose.get_num_threads()
        results = []
        try:
            for n in (1, 2, 3):
                pymeshpose.set_num_threads(n)
                y = cheb_conv(x, lap, w, b)
                results.append((y.detach(), *torch.autograd.grad(y, (x, w, b), g)))
        finally:
            pymeshpose.set_num_threads(threads)
        for other in results[1:]:
            for a, r in zip(other, results[0]):
                assert torch.equal(a, r)

    @pytest.mark.parametrize("fout", [1, 2, 4, 5, 7, 8, 9, 11])
    @pytest.mark.parametrize("k", [2, 3])
    def test_output_space_widths(self, fout, k, simd):
        # F_out = 1 .. 4 fold with a copy of constant width, other widths with a general one; K * F_out
        # (the width of Q = x [W_0 | ... | W_{K-1}]) from 2 to 33 covers every tail of the product's
        # last panel: 1 to 7 columns past a multiple of 8, and a whole 8 or 16
        lap = sphere_lap(2, torch.float32)
        x, w, b = inputs(lap.shape[0], 13, fout, k, batch=3, dtype=torch.float32, grad=True)
        ref = reference(x, lap, w, b)
        y = cheb_conv(x, lap, w, b)
        torch.testing.assert_close(y, ref, **TOL[torch.float32])
        g = torch.randn_like(y)
        for a, r in zip(torch.autograd.grad(y, (x, w, b), g), torch.autograd.grad(ref, (x, w, b), g)):
            torch.testing.assert_close(a, r, **TOL[torch.float32])

    @pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
    def test_gradients_match_torch_path(self, dtype, simd):
        lap = sphere_lap(3, dtype)
        x, w, b = inputs(lap.shape[0], 64, 64, 4, batch=3, dtype=dtype, grad=True)
        y = cheb_conv(x, lap, w, b)
        g = torch.randn_like(y)
        ours = torch.autograd.grad(y, (x, w, b), g)
        ref = torch.autograd.grad(_cheb_conv_torch(x, lap, w, b), (x, w, b), g)
        for a, r in zip(ours, ref):
            torch.testing.assert_close(a, r, **TOL[dtype])

    @pytest.mark.parametrize("k", [1, 2, 3, 5])
    @FORMS
    def test_gradcheck_cpp(self, k, fin, fout):
        lap = sphere_lap(1, torch.float64)
        x, w, b = inputs(lap.shape[0], fin, fout, k, grad=True)
        assert gradcheck(lambda x, w, b: cheb_conv(x, lap, w, b), (x, w, b))

    @FORMS
    def test_gradcheck_nonsymmetric_laplacian(self, fin, fout):
        # L~^T enters the backward pass of both forms (and the output-space forward uses L~ itself)
        lap = nonsymmetric_csr(15)
        x, w, b = inputs(15, fin, fout, 4, grad=True)
        assert gradcheck(lambda x, w, b: cheb_conv(x, lap, w, b), (x, w, b))
        torch.testing.assert_close(cheb_conv(x, lap, w, b), reference(x, lap, w, b))

    @FORMS
    def test_gradcheck_torch_path(self, fin, fout):
        lap = sphere_lap(1, torch.float64)
        x, w, b = inputs(lap.shape[0], fin, fout, 3, grad=True)
        # fast_mode: torch's CSR product can cost milliseconds a call on a busy CPU.
        assert gradcheck(lambda x, w, b: _cheb_conv_torch(x, lap, w, b), (x, w, b), fast_mode=True)

    @pytest.mark.parametrize("fin, fout", [(21, 38), (38, 21)], ids=["input_space", "output_space"])
    def test_float32_simd_equals_baseline(self, fin, fout):
        if not _core._allow_simd(True):
            pytest.skip("this CPU has no AVX2 + FMA")
        lap = sphere_lap(2, torch.float32)
        # widths that are not multiples of 8: the recurrence's 16-wide block and its 5-feature tail
        x, w, b = inputs(lap.shape[0], fin, fout, 5, dtype=torch.float32, grad=True)
        runs = []
        for allow in (True, False):
            _core._allow_simd(allow)
            y = cheb_conv(x, lap, w, b)
            runs.append((y, *torch.autograd.grad(y, (x, w, b), torch.ones_like(y))))
        _core._allow_simd(True)
        for a, r in zip(*runs):
            # float32 sums in another order: their rounding scales with the result's magnitude (grad_W
            # reaches ~50 here), not with each element, so the absolute tolerance does too
            torch.testing.assert_close(a, r, rtol=1e-5, atol=1e-5 * max(1.0, float(r.detach().abs().max())))

    @FORMS
    def test_batched_equals_per_item_and_unbatched(self, fin, fout, simd):
        # B > 1 folds the batch into each vertex's row for the output-space recursions; B = 1 does not
        lap = sphere_lap(2, torch.float64)
        x, w, b = inputs(lap.shape[0], fin, fout, 4, batch=3, grad=True)
        y = cheb_conv(x, lap, w, b)
        g = torch.randn_like(y)
        gx, gw, gb = torch.autograd.grad(y, (x, w, b), g)
        sum_w, sum_b = torch.zeros_like(w), torch.zeros_like(b)
        for i in range(3):
            xi = x[i].detach().requires_grad_()
            yi = cheb_conv(xi, lap, w, b)
            torch.testing.assert_close(yi, y[i], rtol=1e-13, atol=1e-13)
            gxi, gwi, gbi = torch.autograd.grad(yi, (xi, w, b), g[i])
            torch.testing.assert_close(gxi, gx[i], rtol=1e-13, atol=1e-13)
            sum_w, sum_b = sum_w + gwi, sum_b + gbi
        torch.testing.assert_close(sum_w, gw, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(sum_b, gb, rtol=1e-12, atol=1e-12)

    @FORMS
    def test_partial_gradients_and_no_bias(self, fin, fout):
        lap = sphere_lap(2, torch.float64)
        x, w, _ = inputs(lap.shape[0], fin, fout, 3)
        for need_x, need_w in ((True, False), (False, True)):
            xx, ww = x.clone().requires_grad_(need_x), w.clone().requires_grad_(need_w)
            cheb_conv(xx, lap, ww).square().sum().backward()
            xr, wr = x.clone().requires_grad_(need_x), w.clone().requires_grad_(need_w)
            _cheb_conv_torch(xr, lap, wr, None).square().sum().backward()
            for a, r in ((xx, xr), (ww, wr)):
                assert (a.grad is None) == (r.grad is None)
                if a.grad is not None:
                    torch.testing.assert_close(a.grad, r.grad)

    @pytest.mark.parametrize("fin, fout", [(5, 8), (8, 5)], ids=["input_space", "output_space"])
    def test_backward_keeps_x_itself_and_the_higher_terms_only(self, fin, fout):
        # memory kept for training: x (no copy) and, in input space, Z = [T_1 | ... | T_{K-1}], K-1 times
        # x; neither when W needs no gradient (grad_x needs neither)
        lap = sphere_lap(2, torch.float32)
        v, k = lap.shape[0], 4
        x, w, b = inputs(v, fin, fout, k, dtype=torch.float32, grad=True)
        saved = cheb_conv(x, lap, w, b).grad_fn.saved_tensors
        big = [t for t in saved if t is not None and t.numel() >= x.numel()]
        expected = [x.shape] if fout < fin else [x.shape, (2, v, k - 1, fin)]
        assert sorted(t.shape for t in big) == sorted(expected)
        assert any(t.data_ptr() == x.data_ptr() for t in big)
        saved = cheb_conv(x, lap, w.detach(), b).grad_fn.saved_tensors
        assert not [t for t in saved if t is not None and t.numel() >= x.numel()]

    def test_coo_laplacian_and_noncontiguous_x(self):
        lap = sphere_lap(2, torch.float64)
        x, w, b = inputs(lap.shape[0], 6, 4, 3)
        xt = x.transpose(1, 2).contiguous().transpose(1, 2)
        assert not xt.is_contiguous()
        torch.testing.assert_close(cheb_conv(xt, lap.to_sparse_coo(), w, b), cheb_conv(x, lap, w, b))

    def test_empty_batch(self):
        lap = sphere_lap(1, torch.float32)
        x = torch.zeros(0, lap.shape[0], 4, requires_grad=True)
        w = torch.randn(3, 4, 5, requires_grad=True)
        b = torch.randn(5, requires_grad=True)
        y = cheb_conv(x, lap, w, b)
        assert y.shape == (0, lap.shape[0], 5)
        y.sum().backward()
        assert x.grad.shape == x.shape
        torch.testing.assert_close(w.grad, torch.zeros_like(w))
        torch.testing.assert_close(b.grad, torch.zeros_like(b))

    def test_single_vertex_and_isolated_vertices(self):
        one = scaled_laplacian(torch.zeros((0, 3), dtype=torch.int64), 1, dtype=torch.float64)  # L~ = [1]
        x, w, b = inputs(1, 3, 2, 4)
        torch.testing.assert_close(cheb_conv(x, one, w, b), x @ w.sum(0) + b)  # T_k(1) = 1
        lap = scaled_laplacian(torch.tensor([[0, 1, 2]]), 5, dtype=torch.float64)  # vertices 3, 4 isolated
        x, w, b = inputs(5, 3, 2, 3, grad=True)
        torch.testing.assert_close(cheb_conv(x, lap, w, b), reference(x, lap, w, b))
        assert gradcheck(lambda x, w, b: cheb_conv(x, lap, w, b), (x, w, b))

    @pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
    def test_empty_graph_and_empty_batch(self, dtype):
        # no rows at all (V = 0, or B = 0): forward and backward run, in both SIMD and plain kernels
        for lap, (v, batch) in (
            (torch.zeros(0, 0, dtype=dtype).to_sparse_csr(), (0, 2)),
            (sphere_lap(1, dtype), (42, 0)),
        ):
            x, w, b = (t.to(dtype).requires_grad_() for t in inputs(v, 3, 2, 3, batch=batch))
            y = cheb_conv(x, lap, w, b)
            assert y.shape == (batch, v, 2)
            y.sum().backward()
            assert x.grad.shape == x.shape
            assert torch.equal(w.grad, torch.zeros_like(w)) and torch.equal(b.grad, torch.zeros_like(b))

    @pytest.mark.parametrize(
        "change, error, match",
        [
            (
                dict(x=torch.zeros(2, 42, 3, dtype=torch.int64)),
                TypeError,
                r"x: expected dtype float32 or float64, got int64",
            ),
            (
                dict(x=torch.zeros(1, 2, 42, 3, dtype=torch.float64)),
                ValueError,
                r"x: expected shape \(B, N, F\) or \(N, F\), got \(1, 2, 42, 3\)",
            ),
            (
                dict(x=torch.zeros(2, 40, 3, dtype=torch.float64)),
                ValueError,
                r"x: expected 42 rows on axis -2 \(the columns of lap, shape \(42, 42\)\), got shape \(2, 40, 3\)",
            ),
            (
                dict(lap="dense"),
                TypeError,
                r"lap: expected layout torch.sparse_csr \(or sparse_coo\), got torch.strided",
            ),
            (dict(lap="float32"), TypeError, r"lap: expected dtype float64 \(that of x\), got float32"),
            (dict(lap="nonsquare"), ValueError, r"lap: expected a square matrix of shape \(V, V\), got \(40, 42\)"),
            (dict(lap="nan"), ValueError, r"lap: expected finite values, got NaN or inf"),
            (
                dict(weight=torch.zeros(0, 3, 2, dtype=torch.float64)),
                ValueError,
                r"weight: expected shape \(K, F_in, F_out\) with K >= 1, got \(0, 3, 2\)",
            ),
            (
                dict(weight=torch.zeros(3, 4, 2, dtype=torch.float64)),
                ValueError,
                r"weight: expected shape \(K, 3, F_out\), got \(3, 4, 2\)",
            ),
            (
                dict(weight=torch.zeros(3, 3, 2)),
                TypeError,
                r"weight: expected dtype float64 \(that of x\), got float32",
            ),
            (
                dict(weight=torch.full((3, 3, 2), float("inf"), dtype=torch.float64)),
                ValueError,
                r"weight: expected finite values, got NaN or inf",
            ),
            (
                dict(weight=torch.zeros(3, 3, 2, dtype=torch.float64, device="meta")),
                ValueError,
                r"weight: expected device cpu \(that of x\), got meta",
            ),
            (dict(bias=torch.zeros(3, dtype=torch.float64)), ValueError, r"bias: expected shape \(2,\), got \(3,\)"),
            (
                dict(bias=torch.tensor([0.0, float("nan")], dtype=torch.float64)),
                ValueError,
                r"bias: expected finite values, got NaN or inf",
            ),
        ],
    )
    def test_bad_input(self, change, error, match):
        lap = sphere_lap(1, torch.float64)
        x, w, b = inputs(42, 3, 2, 3)
        args = dict(x=x, lap=lap, weight=w, bias=b)
        lap_kind = change.pop("lap", None)
        if lap_kind == "dense":
            args["lap"] = lap.to_dense()
        elif lap_kind == "float32":
            args["lap"] = lap.float()
        elif lap_kind == "nonsquare":
            args["lap"] = lap.to_dense()[:40].to_sparse_csr()
        elif lap_kind == "nan":
            args["lap"] = torch.sparse_csr_tensor(
                lap.crow_indices(), lap.col_indices(), lap.values() / 0.0 * 0.0, size=lap.shape, check_invariants=False
            )
        args.update(change)
        with pytest.raises(error, match=match):
            cheb_conv(**args)

    @pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
    @pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
    def test_native_finiteness_check_finds_every_position(self, dtype, bad):
        # The C++ kernels check lap, weight and bias in one vectorised pass (common/array.hpp
        # all_finite): a bad value anywhere, vector tails included, is found; large finite values,
        # subnormals and -0.0 pass.
        from pymeshpose.graph.laplacian import csr_arrays
        from pymeshpose.ops.chebconv import _cheb_conv_trusted

        lap = sphere_lap(1, dtype)
        x, w, b = (t.to(dtype) for t in inputs(42, 3, 5, 3))
        indptr, indices, values = csr_arrays(lap, "lap")
        big = torch.finfo(dtype).max
        odd = torch.tensor([big, -big, -0.0, torch.finfo(dtype).tiny / 4], dtype=dtype)
        fine_w = w.clone().view(-1)
        fine_w[: odd.numel()] = odd
        _cheb_conv_trusted(indptr, indices, values, x, fine_w.view_as(w), b)
        for name, array in (("lap", values), ("weight", w), ("bias", b)):
            for pos in {0, 1, array.numel() // 2, array.numel() - 2, array.numel() - 1}:
                operands = dict(lap=values, weight=w, bias=b)
                broken = array.clone()
                broken.view(-1)[pos] = bad
                operands[name] = broken
                with pytest.raises(ValueError, match=f"{name}: expected finite values, got NaN or inf"):
                    _cheb_conv_trusted(indptr, indices, operands["lap"], x, operands["weight"], operands["bias"])
                if name == "lap":  # the same check guards sparse_mm
                    with pytest.raises(ValueError, match="a: expected finite values, got NaN or inf"):
                        sparse_mm(
                            torch.sparse_csr_tensor(indptr, indices, broken, size=lap.shape, check_invariants=False), x
                        )

    def test_core_validates_directly(self):
        x = np.zeros((1, 3, 2))
        w = np.zeros((2, 2, 4))
        z, y = np.empty((1, 3, 1, 2)), np.empty((1, 3, 4))  # Z: T_1 .. T_{K-1}
        good = (np.array([0, 1, 2, 3]), np.array([0, 1, 2]), np.ones(3))
        with pytest.raises(ValueError, match=r"lap: expected column indices in \[0, 3\), got 7"):
            _core.cheb_conv_forward(good[0], np.array([0, 7, 2]), good[2], x, w, np.empty(0), z, y)
        with pytest.raises(ValueError, match=r"lap: expected 3 rows \(the vertices of x\), got 2"):
            _core.cheb_conv_forward(np.array([0, 1, 3]), good[1], good[2], x, w, np.empty(0), z, y)
        with pytest.raises(ValueError, match=r"weight: expected shape \(\*, 2, \*\), got \(2, 3, 4\)"):
            _core.cheb_conv_forward(*good, x, np.zeros((2, 3, 4)), np.empty(0), z, y)
        with pytest.raises(ValueError, match=r"z: expected shape \(1, 3, 1, 2\), got \(1, 3, 2, 2\)"):
            _core.cheb_conv_forward(*good, x, w, np.empty(0), np.empty((1, 3, 2, 2)), y)
        with pytest.raises(ValueError, match=r"bias: expected shape \(4,\) or \(0,\), got \(3,\)"):
            _core.cheb_conv_forward(*good, x, w, np.empty(3), z, y)
        with pytest.raises(ValueError, match=r"weight: expected K >= 1 Chebyshev terms, got 0"):
            _core.cheb_conv_forward(*good, x, np.zeros((0, 2, 4)), np.empty(0), np.empty((1, 3, 0, 2)), y)
        with pytest.raises(ValueError, match=r"grad_x: expected shape \(1, 3, 2\), got \(1, 3, 3\)"):
            _core.cheb_conv_backward(*good, x, z, w, y, np.empty((1, 3, 3)), np.empty(0), np.empty(0))
        with pytest.raises(ValueError, match=r"x: expected shape \(1, 3, 2\), got \(1, 2, 2\)"):
            _core.cheb_conv_backward(*good, np.zeros((1, 2, 2)), z, w, y, np.empty(0), np.empty((2, 2, 4)), np.empty(0))
        with pytest.raises(ValueError, match=r"z: expected shape \(1, 3, 1, 2\), got \(1, 3, 2, 2\)"):
            _core.cheb_conv_backward(
                *good, x, np.empty((1, 3, 2, 2)), w, y, np.empty(0), np.empty((2, 2, 4)), np.empty(0)
            )
        with pytest.raises(TypeError):
            _core.cheb_conv_forward(*good, x.astype(np.float32), w, np.empty(0), z, y)
        # F_out < F_in: the output-space form keeps no Z, so z must be (0,)
        w_out, y_out = np.zeros((2, 2, 1)), np.empty((1, 3, 1))
        with pytest.raises(ValueError, match=r"z: expected shape \(0,\) \(F_out < F_in: .*\), got \(1, 3, 1, 2\)"):
            _core.cheb_conv_forward(*good, x, w_out, np.empty(0), z, y_out)
        with pytest.raises(ValueError, match=r"z: expected shape \(0,\) \(F_out < F_in: .*\), got \(1, 3, 1, 2\)"):
            _core.cheb_conv_backward(*good, x, z, w_out, y_out, np.empty(0), np.empty((2, 2, 1)), np.empty(0))
        with pytest.raises(ValueError, match=r"x: expected shape \(1, 3, 2\), got \(0,\)"):
            _core.cheb_conv_backward(
                *good, np.empty(0), np.empty(0), w_out, y_out, np.empty(0), np.empty((2, 2, 1)), np.empty(0)
            )

    @pytest.mark.gpu
    def test_cuda_matches_cpu(self):
        lap = sphere_lap(3, torch.float32)
        x, w, b = inputs(lap.shape[0], 16, 8, 3, dtype=torch.float32)
        y = cheb_conv(x.cuda(), lap.cuda(), w.cuda(), b.cuda())
        assert y.device.type == "cuda"
        torch.testing.assert_close(y.cpu(), cheb_conv(x, lap, w, b), **TOL[torch.float32])
