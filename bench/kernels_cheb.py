"""Benchmark section "cheb": Chebyshev graph convolution, the GraphCNN's hot path.

Cases: B=8 feature maps of 64 -> 64 channels on icospheres with V = 642, 2562, 10242 vertices
(subdivisions 3, 4, 5), K = 3 and 6, forward (no grad) and forward + backward (grads for x, W, b); and,
without a target, 64 -> 3 channels at K = 6 (a last layer to 3D coordinates, where our kernel sums in
output space: its sparse products are B*3 numbers a vertex row instead of 64 a row per item).
References, in the same run:
  (a) torch_geometric's ChebConv, when installed (``pip install torch_geometric``; not a dependency of
      pymeshpose), with the same weights and lambda_max. It takes (N, F) features with an edge_index,
      so the batch runs either as one disjoint-union graph of B*V nodes or as a loop over the B items:
      both are timed in the same turns as the other sides, and the row gives the faster median and names it
      (a choice from one untimed run each let one slow stretch of the chosen one stand as PyG's time: at
      2 threads, V=2562, K=6 it once read 324 ms against 196-199 ms in three other runs).
  (b) the best pure-PyTorch formulation, pymeshpose.ops.chebconv._cheb_conv_torch: one CSR
      torch.sparse.mm per T_k on the shared graph with features folded to (V, B*F), the T_k stacked,
      one fused matmul (the path pymeshpose runs on a GPU).
Targets on forward + backward: >= 5x faster than (a), >= 1.5x faster than (b). The sides run in
turn (ours, (b), (a), ours, ...), so that the machine's drift over the run affects all alike.

All three do the same dense products, 2*B*V*K*F_in*F_out flops forward and 3 times that for forward +
backward (forward, grad_W, grad_x), and at F = 64 they dominate. So no implementation can beat a
reference by more than the reference's time over the time of those products at this CPU's float32
multiply-add peak, measured in the same run at the same thread count (pymeshpose._core._fma_peak_gflops:
independent FMA chains, nothing but the FMA units bounding them). Each row prints that ceiling as
``bound``, and the JSON also holds the peak (``fma_peak_gflops``) and the dense work (``dense_gflop``).
Where ``bound`` is below the target, the target is out of reach on this CPU for any implementation.

``dense_bound`` (64 -> 64 rows) is that ceiling measured rather than computed: ref_ms over the time of the
same dense products with no recursion at all, timed in the same turns, the faster of two ways: our kernel at
K = 1 on (B, V, K*64) features, and torch.addmm (MKL here) on (B*V, K*64) rows (one product forward; the
same three forward + backward). It is the speedup that these products allow if the sparse recursion took no
time (JSON: ``ours_dense_ms``, ``addmm_dense_ms``).
"""

from __future__ import annotations

import torch
import trimesh
from _timing import medians_ms, row

from pymeshpose import _core
from pymeshpose.graph import laplacian, largest_eigenvalue, scaled_laplacian
from pymeshpose.ops import cheb_conv
from pymeshpose.ops.chebconv import _cheb_conv_torch

BATCH, CHANNELS = 8, 64
TARGET_VS_PYG, TARGET_VS_TORCH = 5.0, 1.5


def _pyg_runners(faces, num_vertices: int, lam: float, weight: torch.Tensor):
    """PyG ChebConv closures (name -> fn(x (B, V, F_in)) -> (B, V, F_out)) with our weights (K, F_in,
    F_out), or {} without PyG."""
    try:
        from torch_geometric.nn import ChebConv as PygChebConv
    except ImportError:
        return {}
    k, fin, fout = weight.shape
    conv = PygChebConv(fin, fout, K=k, normalization="sym", bias=True)
    with torch.no_grad():
        for lin, w in zip(conv.lins, weight):
            lin.weight.copy_(w.T)
        conv.bias.zero_()
    # torch.tensor copies: trimesh's cached edge array is read-only, which torch.as_tensor warns about
    e = torch.tensor(
        trimesh.Trimesh(vertices=torch.zeros(num_vertices, 3).numpy(), faces=faces, process=False).edges_unique.T,
        dtype=torch.int64,
    )
    edge_index = torch.cat([e, e.flip(0)], dim=1)
    offsets = torch.arange(BATCH).repeat_interleave(edge_index.shape[1]) * num_vertices
    union = edge_index.repeat(1, BATCH) + offsets
    lam_t = torch.tensor(lam)

    def disjoint_union(x):
        return conv(x.reshape(-1, fin), union, lambda_max=lam_t).reshape(*x.shape[:2], fout)

    def loop(x):
        return torch.stack([conv(xb, edge_index, lambda_max=lam_t) for xb in x])

    return {"PyG ChebConv (disjoint union)": disjoint_union, "PyG ChebConv (loop over B)": loop}


def _fwd(fn, x):
    def run():
        with torch.no_grad():
            fn(x)

    return run


def _fwd_bwd(fn, x, params, grad):
    def run():
        for p in params:
            p.grad = None
        fn(x).backward(grad)

    return run


def _with_bound(r: dict, dense_gflop: float, peak_gflops: float) -> dict:
    """Row r with the dense work, the peak and ``bound`` = ref_ms over the dense products' time at the peak."""
    dense_ms = dense_gflop / peak_gflops * 1e3
    return {
        **r,
        "dense_gflop": dense_gflop,
        "fma_peak_gflops": peak_gflops,
        "bound": None if r["ref_ms"] is None else r["ref_ms"] / dense_ms,
    }


def _dense_only(x: torch.Tensor, lap: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, grad: torch.Tensor):
    """Closures (fwd, fwd+bwd) of the dense products of a K-term layer without its recursion, our kernel's and
    torch.addmm's: X (B*V, K*F_in) times W (K*F_in, F_out) plus the bias, then grad_W = X^T grad_y and
    grad_X = grad_y W^T (the flops of the forward and backward of K terms on F_in)."""
    k, fin, fout = weight.shape
    g = torch.Generator().manual_seed(1)
    xw = torch.randn(*x.shape[:2], k * fin, generator=g).requires_grad_()
    ww = weight.detach().reshape(1, k * fin, fout).clone().requires_grad_()
    bw = bias.detach().clone().requires_grad_()
    x2 = xw.detach().reshape(-1, k * fin).clone().requires_grad_()
    w2 = ww.detach()[0].clone().requires_grad_()
    grad2 = grad.reshape(-1, fout)
    ours = {
        "fwd": _fwd(lambda t: cheb_conv(t, lap, ww, bw), xw),
        "fwd+bwd": _fwd_bwd(lambda t: cheb_conv(t, lap, ww, bw), xw, (xw, ww, bw), grad),
    }
    addmm = {
        "fwd": _fwd(lambda t: torch.addmm(bw, t, w2), x2),
        "fwd+bwd": _fwd_bwd(lambda t: torch.addmm(bw, t, w2), x2, (x2, w2, bw), grad2),
    }
    return ours, addmm


def cases(threads: int, quick: bool) -> list[dict]:
    rows = []
    peak = _core._fma_peak_gflops(0.05 if quick else 0.3)  # at the thread count kernels.py has set
    for subdivisions in (3,) if quick else (3, 4, 5):
        mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
        faces, nv = mesh.faces, len(mesh.vertices)
        lam = largest_eigenvalue(laplacian(faces, nv, dtype=torch.float64))
        lap = scaled_laplacian(faces, nv, lambda_max=lam)
        repeat = 3 if quick else {642: 20, 2562: 10}.get(nv, 5)
        warmup = 1 if quick or nv > 5000 else 3
        for k, fin, fout in ((3, CHANNELS, CHANNELS), (6, CHANNELS, CHANNELS), (6, CHANNELS, 3)):
            targeted = fout == CHANNELS  # the targets are the issue's, for 64 -> 64
            g = torch.Generator().manual_seed(0)
            x = torch.randn(BATCH, nv, fin, generator=g).requires_grad_()
            weight = (torch.randn(k, fin, fout, generator=g) / fin**0.5).requires_grad_()
            bias = torch.zeros(fout, requires_grad=True)
            grad = torch.randn(BATCH, nv, fout, generator=g)

            def ours(x):
                return cheb_conv(x, lap, weight, bias)

            def torch_path(x):
                return _cheb_conv_torch(x, lap, weight, bias)

            pyg = _pyg_runners(faces, nv, lam, weight.detach())
            with torch.no_grad():
                y = ours(x)
                torch.testing.assert_close(torch_path(x), y, rtol=1e-3, atol=1e-3)
                for fn in pyg.values():
                    torch.testing.assert_close(fn(x), y, rtol=1e-3, atol=1e-3)
            case = f"B={BATCH} V={nv} {fin}->{fout} K={k}"
            params = (x, weight, bias)
            dense_ours, dense_addmm = _dense_only(x, lap, weight, bias, grad)
            for mode, make, target_pyg, target_torch in (
                ("fwd", lambda fn: _fwd(fn, x), None, None),
                (
                    "fwd+bwd",
                    lambda fn: _fwd_bwd(fn, x, params, grad),
                    TARGET_VS_PYG if targeted else None,
                    TARGET_VS_TORCH if targeted else None,
                ),
            ):
                # In turn (ours, torch, PyG, [the dense products alone,] ours, ...): the machine's drift
                # affects all sides alike.
                fns = [make(ours), make(torch_path), *map(make, pyg.values())]
                dense_fns = [dense_ours[mode], dense_addmm[mode]] if targeted else []
                times = medians_ms(fns + dense_fns, repeat, warmup)
                ours_ms, torch_ms, *pyg_ms = times[: len(fns)]
                dense_ms = times[len(fns) :]
                dense = (1 if mode == "fwd" else 3) * 2 * BATCH * nv * k * fin * fout / 1e9
                # PyG's row: the faster of its two batchings, each timed in the same turns
                fastest_pyg = sorted(zip(pyg, pyg_ms), key=lambda t: t[1])[:1]
                for name, ms, target in (
                    ("torch sparse.mm+matmul", torch_ms, target_torch),
                    *((name, ms, target_pyg) for name, ms in fastest_pyg),
                ):
                    r = _with_bound(row(f"cheb_conv {mode}", case, ours_ms, name, ms, target), dense, peak)
                    if dense_ms:
                        r = {
                            **r,
                            "ours_dense_ms": dense_ms[0],
                            "addmm_dense_ms": dense_ms[1],
                            "dense_bound": ms / min(dense_ms),
                        }
                    rows.append(r)
    return rows
