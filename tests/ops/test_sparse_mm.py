import numpy as np
import pytest
import torch
import trimesh
from torch.autograd import gradcheck

from pymeshpose import _core
from pymeshpose.graph import laplacian
from pymeshpose.ops import sparse_mm
from pymeshpose.ops.sparse_mm import _sparse_mm_torch


def random_csr(m, n, density=0.1, dtype=torch.float64, seed=0):
    g = torch.Generator().manual_seed(seed)
    dense = torch.randn(m, n, generator=g, dtype=dtype) * (torch.rand(m, n, generator=g) < density)
    return dense.to_sparse_csr(), dense


def with_values(a, values):
    return torch.sparse_csr_tensor(a.crow_indices(), a.col_indices(), values, size=a.shape, check_invariants=False)


class TestSparseMM:
    @pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
    def test_matches_dense_product(self, dtype):
        a, dense = random_csr(50, 80, dtype=dtype)
        x = torch.randn(4, 80, 7, dtype=dtype)
        tol = dict(rtol=1e-5, atol=1e-5) if dtype == torch.float32 else dict(rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(sparse_mm(a, x), dense @ x, **tol)
        torch.testing.assert_close(_sparse_mm_torch(a, x), dense @ x, **tol)

    def test_mesh_laplacian_unbatched_and_coo(self):
        m = trimesh.creation.icosphere(subdivisions=3)
        lap = laplacian(m.faces, len(m.vertices), dtype=torch.float64)
        x = torch.randn(len(m.vertices), 5, dtype=torch.float64)
        y = sparse_mm(lap, x)
        assert y.shape == (len(m.vertices), 5)
        torch.testing.assert_close(y, lap.to_dense() @ x)
        torch.testing.assert_close(sparse_mm(lap.to_sparse_coo(), x), y)

    def test_batched_equals_per_item(self):
        a, _ = random_csr(30, 20)
        x = torch.randn(3, 20, 4, dtype=torch.float64)
        y = sparse_mm(a, x)
        for b in range(3):
            torch.testing.assert_close(y[b], sparse_mm(a, x[b]), rtol=0, atol=0)

    def test_unsorted_and_repeated_columns_add_up(self):
        a = torch.sparse_csr_tensor(
            torch.tensor([0, 3, 3]),
            torch.tensor([2, 0, 2]),
            torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64),
            size=(2, 3),
            check_invariants=False,
        )
        x = torch.arange(6, dtype=torch.float64).reshape(3, 2)  # rows [0, 1], [2, 3], [4, 5]
        expected = torch.tensor([[2 * 0 + (1 + 3) * 4, 2 * 1 + (1 + 3) * 5], [0, 0]], dtype=torch.float64)
        torch.testing.assert_close(sparse_mm(a, x), expected)

    @pytest.mark.parametrize("path", [sparse_mm, _sparse_mm_torch])
    def test_gradcheck(self, path):
        a, _ = random_csr(12, 9, density=0.3)
        x = torch.randn(2, 9, 3, dtype=torch.float64, requires_grad=True)
        # fast_mode for the torch path only: torch's CSR product can cost milliseconds a call on a busy CPU.
        assert gradcheck(lambda x: path(a, x), (x,), fast_mode=path is _sparse_mm_torch)

    def test_gradient_matches_torch_path(self):
        a, _ = random_csr(40, 25, dtype=torch.float32)
        x = torch.randn(3, 25, 6, requires_grad=True)
        g = torch.randn(3, 40, 6)
        (gx,) = torch.autograd.grad(sparse_mm(a, x), x, g)
        (ref,) = torch.autograd.grad(_sparse_mm_torch(a, x), x, g)
        torch.testing.assert_close(gx, ref)

    def test_values_get_no_gradient(self):
        a, _ = random_csr(5, 4)
        a.requires_grad_(True)
        x = torch.randn(4, 2, dtype=torch.float64, requires_grad=True)
        sparse_mm(a, x).sum().backward()
        assert a.grad is None and x.grad is not None

    def test_empty(self):
        a, _ = random_csr(6, 5)
        x = torch.zeros(0, 5, 3, dtype=torch.float64, requires_grad=True)
        y = sparse_mm(a, x)
        assert y.shape == (0, 6, 3)
        y.sum().backward()
        assert x.grad.shape == (0, 5, 3)
        empty = torch.zeros(0, 5, dtype=torch.float64).to_sparse_csr()
        assert sparse_mm(empty, torch.randn(2, 5, 3, dtype=torch.float64)).shape == (2, 0, 3)
        no_cols = torch.zeros(4, 0, dtype=torch.float64).to_sparse_csr()
        torch.testing.assert_close(
            sparse_mm(no_cols, torch.zeros(0, 3, dtype=torch.float64)), torch.zeros(4, 3, dtype=torch.float64)
        )

    def test_noncontiguous_input(self):
        a, dense = random_csr(10, 8)
        x = torch.randn(3, 5, 8, dtype=torch.float64).transpose(1, 2)
        assert not x.is_contiguous()
        torch.testing.assert_close(sparse_mm(a, x), dense @ x)

    @pytest.mark.parametrize(
        "make, error, match",
        [
            (
                lambda a, x: (a.to_dense(), x),
                TypeError,
                r"a: expected layout torch.sparse_csr \(or sparse_coo\), got torch.strided",
            ),
            (lambda a, x: (a, x.int()), TypeError, r"x: expected dtype float32 or float64, got int32"),
            (lambda a, x: (a, x.float()), TypeError, r"a: expected dtype float32 \(that of x\), got float64"),
            (
                lambda a, x: (a, x[:, :4]),
                ValueError,
                r"x: expected 5 rows on axis -2 \(the columns of a, shape \(6, 5\)\), got shape \(2, 4, 3\)",
            ),
            (lambda a, x: (a, x[None]), ValueError, r"x: expected shape \(B, N, F\) or \(N, F\), got \(1, 2, 5, 3\)"),
            (lambda a, x: (a, [1.0]), TypeError, r"x: expected a torch.Tensor, got list"),
            (
                lambda a, x: (with_values(a, a.values() * float("nan")), x),
                ValueError,
                r"a: expected finite values, got NaN or inf",
            ),
        ],
    )
    def test_bad_input(self, make, error, match):
        a, _ = random_csr(6, 5, density=0.5)
        x = torch.randn(2, 5, 3, dtype=torch.float64)
        with pytest.raises(error, match=match):
            sparse_mm(*make(a, x))

    def test_core_rejects_malformed_csr_and_shapes(self):
        x = np.ones((1, 3, 2))
        out = np.empty((1, 2, 2))
        with pytest.raises(ValueError, match=r"a: expected column indices in \[0, 3\), got 3"):
            _core.sparse_mm_forward(np.array([0, 1, 2]), np.array([0, 3]), np.ones(2), x, out)
        with pytest.raises(ValueError, match=r"a: expected indptr\[-1\] == nnz == 2, got 5"):
            _core.sparse_mm_forward(np.array([0, 1, 5]), np.array([0, 1]), np.ones(2), x, out)
        with pytest.raises(ValueError, match=r"out: expected shape \(1, 2, 2\), got \(1, 3, 2\)"):
            _core.sparse_mm_forward(np.array([0, 1, 2]), np.array([0, 1]), np.ones(2), x, np.empty((1, 3, 2)))
        with pytest.raises(TypeError):
            _core.sparse_mm_forward(np.array([0, 1, 2]), np.array([0, 1]), np.ones(2), x.astype(np.float32), out)

    @pytest.mark.gpu
    def test_cuda_matches_cpu(self):
        a, _ = random_csr(30, 20, dtype=torch.float32)
        x = torch.randn(3, 20, 4)
        torch.testing.assert_close(sparse_mm(a.cuda(), x.cuda()).cpu(), sparse_mm(a, x))
