"""A small call of every public function that reaches the C++ core, for leak and thread checks.

Shared by tests/reliability (test_memory.py, test_concurrency.py, through conftest.py's fixtures) and
bench/memory.py, which load this file by path: one definition of the workload.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import torch
import trimesh

from pymeshpose import geometry, graph, metrics, ops, render
from pymeshpose.geometry import random_rotations


def kernel_workload(seed: int) -> dict[str, Callable[[], object]]:
    """Small calls of every public function that reaches the C++ core, forward and backward.

    Inputs are drawn from ``seed``; each call returns its outputs (tensors, arrays, floats, tuples)
    and may run any number of times and from any thread (inputs are read-only, results fresh).
    """
    rng = np.random.default_rng(seed)
    gen = torch.Generator().manual_seed(seed)
    f64 = torch.float64

    def randn(*shape):
        return torch.randn(*shape, generator=gen, dtype=f64)

    sphere = trimesh.creation.icosphere(subdivisions=2, radius=30.0)
    faces = torch.from_numpy(np.asarray(sphere.faces, np.int64))
    nv = len(sphere.vertices)
    lap = graph.scaled_laplacian(faces, nv, dtype=f64)
    x, weight, bias, grad_y = randn(2, nv, 8), randn(3, 8, 4), randn(4), randn(2, nv, 4)
    weight_wide, bias_wide, grad_wide = randn(3, 8, 16), randn(16), randn(2, nv, 16)  # F_out >= F_in
    dense = torch.from_numpy(rng.normal(size=(40, nv)) * (rng.random((40, nv)) < 0.05))
    a = dense.to_sparse_csr()
    src = randn(4, 50, 3) * 30
    R_true = random_rotations(4, dtype=f64, generator=gen)
    dst = src @ R_true.mT + randn(4, 50, 3)
    K = torch.tensor([[500.0, 0, 32], [0, 500, 24], [0, 0, 1]], dtype=f64)
    uv = torch.from_numpy(rng.uniform(0, 64, (16, 2)))
    pts_cam = randn(300, 3) * 30 + torch.tensor([0.0, 0, 600], dtype=f64)
    points = rng.normal(size=(500, 3)) * 30
    index = metrics.ModelIndex(points)
    queries = rng.normal(size=(200, 3)) * 40
    R_gt = random_rotations(8, dtype=f64, generator=gen).numpy()
    R_est = random_rotations(8, dtype=f64, generator=gen).numpy()
    t_gt = rng.normal(size=(8, 3)) * 10 + np.array([0, 0, 600])
    t_est = t_gt + rng.normal(size=(8, 3)) * 10
    objects = [
        render.RenderObject(np.asarray(sphere.vertices), faces.numpy(), R, t, colors=c)
        for R, t, c in (
            (R_gt[0], np.array([-20.0, 0, 400]), None),
            (R_gt[1], np.array([20.0, 5, 450]), rng.random((nv, 3))),
        )
    ]
    Kn = K.numpy()

    def sparse_mm():
        xx = x.clone().requires_grad_()
        out = ops.sparse_mm(a, xx)
        out.backward(torch.ones_like(out))
        return out.detach(), xx.grad

    def cheb_conv(w=weight, b=bias, gy=grad_y):
        xx, ww, bb = (t.clone().requires_grad_() for t in (x, w, b))
        y = ops.cheb_conv(xx, lap, ww, bb)
        y.backward(gy)
        return y.detach(), xx.grad, ww.grad, bb.grad

    def procrustes():
        s, d = src.clone().requires_grad_(), dst.clone().requires_grad_()
        R = ops.procrustes(s, d)
        R.backward(torch.ones_like(R))
        return R.detach(), s.grad, d.grad

    def ray_rotation():
        u = uv.clone().requires_grad_()
        R = geometry.ray_rotation(u, K)
        R.backward(torch.ones_like(R))
        return R.detach(), u.grad

    def rendering():
        r = render.render(objects, Kn, 48, 64)
        return r.rgb, r.depth, r.ids

    def masks():
        m = render.render_masks(objects, Kn, 48, 64)
        return m.full, m.visible, m.px_count_all

    return {
        "graph.mesh_edges": lambda: graph.mesh_edges(faces, nv),
        "graph.scaled_laplacian (Lanczos)": lambda: graph.scaled_laplacian(faces, nv, dtype=f64).values(),
        "ops.sparse_mm": sparse_mm,
        "ops.cheb_conv (output space)": cheb_conv,
        "ops.cheb_conv (input space)": lambda: cheb_conv(weight_wide, bias_wide, grad_wide),
        "ops.procrustes": procrustes,
        "geometry.ray_rotation": ray_rotation,
        "geometry.project": lambda: geometry.project(pts_cam, K),
        "metrics.ModelIndex": lambda: metrics.ModelIndex(points).query(queries),
        "metrics.add": lambda: metrics.add(index, R_gt, t_gt, R_est, t_est),
        "metrics.adi": lambda: metrics.adi(index, R_gt, t_gt, R_est, t_est),
        "metrics.proj2d": lambda: metrics.proj2d(index, Kn, R_gt, t_gt, R_est, t_est),
        "render.render": rendering,
        "render.render_masks": masks,
    }


def same(a, b) -> bool:
    """Bitwise equality of two results (tensors, arrays, numbers, or tuples/lists of them)."""
    if isinstance(a, (tuple, list)):
        return isinstance(b, (tuple, list)) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b)
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b)
    return a == b
